"""Adversaries: ``history [N, H, p] -> history_adv [N, H, p]`` TensorDict modules, registered by name.

Every public module here is imported when the registry is first queried.
"""
