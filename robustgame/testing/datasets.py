"""Contract check of datasets: named splits of ``{history, future, x0}`` and a normaliser."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Callable

import torch

from robustgame import keys
from robustgame.errors import ConfigError
from robustgame.registry import spec
from robustgame.testing._common import Check, guarded

__all__ = ["check_dataset"]

REQUIRED_SPLITS = ("train", "test", "ood", "extra")


def _accepts(c: Check, arg: str) -> bool:
    factory = spec("dataset", c.component).factory if isinstance(c.component, str) else c.component
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == arg or p.kind is p.VAR_KEYWORD for p in params)


@guarded
def check_dataset(dataset: str | Callable[..., Any], **kwargs: Any) -> None:
    """Check a dataset, made with ``dtype="float64"`` and ``kwargs`` (keep them small: every split
    is generated, twice for the determinism check, unless the dataset caches).

    ``info`` is a ``DatasetInfo`` whose names match its sizes; the splits include
    ``train, test, ood, extra``; each is a TensorDict ``[N]`` of exactly ``history [N, H, p]``,
    ``future [N, F, q]``, ``x0 [N, n]`` in float64 on the CPU; ``split`` returns a copy; the
    same arguments give the same data (generated again, not read from a disk cache); the
    normaliser's history mean is the training split's; an unknown split is a ``ConfigError``.

    Raises:
        AssertionError: naming the dataset and what failed.
    """
    from robustgame.datasets.base import DatasetInfo, Normalizer

    c = Check("dataset", dataset, {"dtype": "float64", **kwargs})
    ds = c.section("info").build()
    info = ds.info
    c.require(isinstance(info, DatasetInfo), f"info must be a DatasetInfo, got {type(info).__name__}")
    c.require(len(info.channel_names) == info.in_channels,
              f"info names {len(info.channel_names)} history channels but in_channels = {info.in_channels}")
    if info.future_channel_names:
        c.require(len(info.future_channel_names) == info.out_channels,
                  f"info names {len(info.future_channel_names)} future channels, out_channels = {info.out_channels}")
    if info.ego_channels is not None:
        c.require(len(info.ego_channels) == info.out_channels
                  and all(0 <= e < info.in_channels for e in info.ego_channels),
                  f"ego_channels {info.ego_channels} must name a history channel per future channel")
    if info.adversary_channels is not None:
        c.require(all(0 <= a < info.in_channels for a in info.adversary_channels),
                  f"adversary_channels {info.adversary_channels} outside [0, {info.in_channels})")
    c.require(info.dt is None or info.dt > 0, f"dt must be None or > 0, got {info.dt}")
    c.require(set(REQUIRED_SPLITS) <= set(ds.split_names),
              f"splits must include {list(REQUIRED_SPLITS)}, got {list(ds.split_names)}")

    c.section("splits")
    shapes = {keys.HISTORY: (info.history_len, info.in_channels), keys.FUTURE: (info.horizon, info.out_channels),
              keys.X0: (info.state_dim,)}
    for split in ds.split_names:
        td = ds.split(split)
        c.require(td.batch_dims == 1, f"split {split!r} must have batch_size [N], got {list(td.batch_size)}")
        n = td.batch_size[0]
        c.require(set(td.keys()) == set(shapes), f"split {split!r} must hold exactly {sorted(shapes)}, got "
                  f"{sorted(td.keys())}")
        for key, tail in shapes.items():
            t = td.get(key)
            c.require(tuple(t.shape) == (n, *tail), f"split {split!r}: {key} is {list(t.shape)}, info says "
                      f"{[n, *tail]}")
            c.require(t.dtype == torch.float64, f"split {split!r}: {key} is {t.dtype}, asked for float64")
            c.require(t.device.type == "cpu", f"split {split!r}: {key} is on {t.device}, expected the CPU")
            c.require(torch.isfinite(t).all(), f"split {split!r}: {key} has NaN or inf")
    train = ds.split("train")
    before = train.get(keys.HISTORY).clone()
    train.get(keys.HISTORY).add_(1.0)
    c.require(torch.equal(ds.split("train").get(keys.HISTORY), before),
              "split() must return a copy: changing it changed the dataset")

    c.section("normaliser and determinism")
    norm = ds.normalizer
    c.require(isinstance(norm, Normalizer), f"normalizer must be a Normalizer, got {type(norm).__name__}")
    tr = ds.split("train")
    c.require(tuple(norm.history_mean.shape) == (info.in_channels,) and
              tuple(norm.future_std.shape) == (info.out_channels,), "normaliser statistics have the wrong sizes")
    c.close(norm.history_mean.double(), tr.get(keys.HISTORY).reshape(-1, info.in_channels).mean(0),
            "the normaliser's history_mean must be the training split's per-channel mean")
    # a second instance, generated afresh rather than read from the first one's disk cache
    again = c.build(cache=False) if _accepts(c, "cache") else c.build()
    for split in ("train", "test"):
        c.require(torch.equal(again.split(split).get(keys.HISTORY), ds.split(split).get(keys.HISTORY)),
                  f"the same arguments must give the same {split!r} split")
    with c.raises(ConfigError, "an unknown split name", match="split"):
        ds.split("no_such_split")
    fields = {f.name for f in dataclasses.fields(info)}
    c.require({"history_len", "in_channels", "horizon", "out_channels", "state_dim", "dt"} <= fields,
              f"DatasetInfo lacks fields: {fields}")
