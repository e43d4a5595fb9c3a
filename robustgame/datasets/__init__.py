"""Datasets: registered generators and loaders that return TensorDicts with ``batch_size=[N]``.

Every public module here is imported when the registry is first queried, so a new file with
an ``@register("dataset", ...)`` class is all it takes to add one.
"""
