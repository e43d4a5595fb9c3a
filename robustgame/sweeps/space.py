"""Random search spaces of a sweep: ``--sample KEY=DIST(ARGS)`` and ``--num-samples N``.

Three distributions, written as on the command line::

    game.lambda_f=loguniform:0.1,10       log-uniform on [0.1, 10]   (both ends positive)
    pgd.lr=uniform:1e-3,4e-3              uniform on [1e-3, 4e-3]
    forecaster.hidden_size=choice:32,64   one of the values, equally likely (YAML values)

``DIST(ARGS)`` is the same (``loguniform(0.1,10)``; quote it in a shell, which reads the
parentheses itself).

:func:`sample_points` draws ``N`` points from them with ``numpy.random.default_rng(search_seed)``
(key by key, in the order given), so a point is fixed by the search seed; the sweep also
records the drawn points in ``sweep.yaml``, and a resumed sweep runs those. Drawn numbers are
rounded to 4 significant digits, so that folder names and tables stay readable and a value
reads back from YAML exactly; ``choice`` values are taken as given (use it for integers).

The distributions are those of Ray Tune's ``tune.uniform``, ``tune.loguniform`` and
``tune.choice``; the sampler is this module's own, so that planning a sweep needs no Ray and
the points do not depend on Ray's version.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from robustgame.configuration.loader import safe_load
from robustgame.errors import ConfigError

__all__ = ["DISTRIBUTIONS", "Distribution", "parse_space", "sample_points", "SIGNIFICANT_DIGITS"]

#: The distributions ``--sample`` accepts.
DISTRIBUTIONS = ("uniform", "loguniform", "choice")
#: Drawn numbers keep this many significant digits.
SIGNIFICANT_DIGITS = 4


class Distribution:
    """One key's distribution: ``kind`` (one of :data:`DISTRIBUTIONS`) and its ``args``
    (``[low, high]``, or the choice's values); ``text`` is how it was written."""

    def __init__(self, kind: str, args: list[Any], text: str):
        self.kind, self.args, self.text = kind, args, text

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        lo, hi = self.args
        if self.kind == "uniform":
            x = rng.uniform(lo, hi)
        else:
            x = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        return min(max(float(f"{x:.{SIGNIFICANT_DIGITS}g}"), lo), hi)  # rounding stays inside the range

    def __repr__(self) -> str:
        return f"Distribution({self.text!r})"


def _split_top_level(raw: str) -> list[str]:
    """Split on commas that are not inside [...] or {...} (so list values survive): a ``--grid``
    item's values (:func:`robustgame.sweeps.plan.parse_grid`) and a distribution's arguments."""
    parts, depth, cur = [], 0, []
    for ch in raw:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return parts


def _split_args(raw: str) -> list[str]:
    return [p.strip() for p in _split_top_level(raw)]


def _parse_one(key: str, text: str) -> Distribution:
    m = re.fullmatch(r"\s*([A-Za-z_]+)\s*(?:\((.*)\)|:(.*))\s*", text, flags=re.S)
    where = f"--sample {key}={text}"
    if not m:
        raise ConfigError(f"{where}: write a distribution, e.g. {key}=loguniform:0.1,10, {key}=uniform:0,1 or "
                          f"{key}=choice:32,64 (overrides of every run that come after --sample go with --set)")
    kind, raw = m.group(1), m.group(2) if m.group(2) is not None else m.group(3)
    if kind not in DISTRIBUTIONS:
        close = difflib.get_close_matches(kind, DISTRIBUTIONS, n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"{where}: unknown distribution {kind!r}{hint}; use one of {', '.join(DISTRIBUTIONS)}")
    parts = _split_args(raw) if raw.strip() else []
    if any(not p for p in parts):
        raise ConfigError(f"{where}: an empty argument")
    try:
        values = [safe_load(p) for p in parts]
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: an argument is not valid YAML ({exc})") from None
    if kind == "choice":
        if not values:
            raise ConfigError(f"{where}: choice needs at least one value")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ConfigError(f"{where}: a value is given twice")
        return Distribution(kind, values, f"choice({', '.join(parts)})")
    if len(values) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise ConfigError(f"{where}: {kind} takes two numbers, low and high, e.g. {kind}(0.1,10)")
    lo, hi = (float(v) for v in values)
    if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
        raise ConfigError(f"{where}: {kind} needs finite low < high, got {lo} and {hi}")
    if kind == "loguniform" and lo <= 0:
        raise ConfigError(f"{where}: loguniform needs a positive low end, got {lo} (use uniform for ranges through 0)")
    return Distribution(kind, [lo, hi], f"{kind}({parts[0]}, {parts[1]})")


def parse_space(items: Sequence[str] | Mapping[str, str]) -> dict[str, Distribution]:
    """``["game.lambda_f=loguniform(0.1,10)", ...]`` (or ``{key: "loguniform(0.1,10)"}``, as
    ``sweep.yaml`` stores it) -> ``{key: Distribution}`` in the order given.

    Raises:
        ConfigError: not ``KEY=DIST(ARGS)``, an unknown distribution (with a suggestion), bad
            arguments, a key given twice, or ``seed``.
    """
    pairs: list[tuple[str, str]]
    if isinstance(items, Mapping):
        pairs = [(str(k), str(v)) for k, v in items.items()]
    else:
        pairs = []
        for item in items:
            if "=" not in item:
                raise ConfigError(f"--sample item {item!r} must look like key.sub=DIST(...), e.g. "
                                  f"game.lambda_f=loguniform(0.1,10)")
            key, text = item.split("=", 1)
            pairs.append((key.strip(), text))
    space: dict[str, Distribution] = {}
    for key, text in pairs:
        if not key or not all(key.split(".")):
            raise ConfigError(f"--sample key {key!r} has an empty part; write key.sub=DIST(...)")
        if key == "seed":
            raise ConfigError("sweep seeds with --seeds, not --sample seed=...")
        if key in space:
            raise ConfigError(f"--sample names {key!r} twice")
        space[key] = _parse_one(key, text)
    return space


def sample_points(space: Mapping[str, Distribution], num_samples: int, search_seed: int) -> list[dict[str, Any]]:
    """``num_samples`` points ``{key: value}`` drawn from ``space`` with
    ``numpy.random.default_rng(search_seed)``, one after the other, each key in order."""
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ConfigError(f"--num-samples must be a positive integer, got {num_samples!r}")
    if isinstance(search_seed, bool) or not isinstance(search_seed, int) or search_seed < 0:
        raise ConfigError(f"--search-seed must be a non-negative integer, got {search_seed!r}")
    rng = np.random.default_rng(search_seed)
    return [{k: d.draw(rng) for k, d in space.items()} for _ in range(num_samples)]
