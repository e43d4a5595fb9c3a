"""Game solvers: seek a local equilibrium of min over one parameter set, max over another.

Every public module here is imported when the registry is first queried.
"""
