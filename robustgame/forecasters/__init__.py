"""Forecasters: ``history [N, H, p] -> forecast [N, F, q]`` TensorDict modules, registered by name.

Every public module here is imported when the registry is first queried.
"""
