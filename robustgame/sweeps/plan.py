"""A sweep's plan: seeds × points (grid points, sampled points), each run's folder and
configuration, and its state on disk.

:func:`plan_sweep` turns ``--seeds``/``--grid``/``--sample`` into a :class:`SweepPlan`, saved as
``DIR/sweep.yaml`` so a restarted sweep finds the same runs (:func:`load_plan`); the runs are
executed by :mod:`robustgame.sweeps.run`.
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

from robustgame.atomic_io import atomic_write_text
from robustgame.plain import json_round_trip
from robustgame.errors import ConfigError, RobustGameError, RunLockedError
from robustgame.configuration.loader import (ExperimentConfig, apply_overrides, config_from_dict, read_composed,
                                             read_config_file, safe_load)
from robustgame.runner.rundir import RunDir
from robustgame.sweeps.space import _split_top_level, parse_space, sample_points

__all__ = ["SweepRun", "SweepPlan", "parse_seeds", "parse_grid", "plan_sweep", "plan_sweeps", "load_plan",
           "load_plans", "run_state", "is_finished", "PLAN_FILE", "GROUP_FILE"]

PLAN_FILE = "sweep.yaml"
#: In the directory of several sweeps started together (:func:`plan_sweeps`): their folder names.
GROUP_FILE = "sweeps.yaml"
_PLAN_FILE = PLAN_FILE


# -- parsing the command line's --seeds and --grid ---------------------------------------
def parse_seeds(text: str | int | Iterable[int]) -> list[int]:
    """``"0-9"``, ``"0,3,7"``, ``"0-4,10"`` (or an int, or integers) -> sorted distinct seeds."""
    if isinstance(text, int):
        return [text]
    if not isinstance(text, str):
        seeds = sorted({int(s) for s in text})
        if not seeds:
            raise ConfigError("no seeds given; pass e.g. --seeds 0-4")
        return seeds
    seeds: set[int] = set()
    for part in text.replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ConfigError(f"--seeds: {part!r} is not a seed or a range; write e.g. 0-9 or 0,3,7 or 0-4,10")
        lo, hi = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if hi < lo:
            raise ConfigError(f"--seeds: the range {part!r} is empty (write low-high, e.g. 0-9)")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def parse_grid(items: Sequence[str] | Mapping[str, Sequence[Any]]) -> dict[str, list[Any]]:
    """``["game.lambda_f=1,2,5", "controller.u_min=[-1],[-2]"]`` -> ``{key: [values]}``.

    Values are parsed by the runner's own YAML reader (:func:`~robustgame.configuration.loader.safe_load`,
    so ``1e-3`` is a number, as in a configuration file); commas inside brackets belong to the
    value. A mapping is checked and returned as lists.
    """
    if isinstance(items, Mapping):
        grid = {str(k): list(v) if isinstance(v, (list, tuple)) else [v] for k, v in items.items()}
    else:
        grid = {}
        for item in items:
            if "=" not in item:
                raise ConfigError(f"--grid item {item!r} must look like key.sub=v1,v2,... (e.g. game.lambda_f=1,2,5)")
            key, raw = item.split("=", 1)
            key = key.strip()
            if key in grid:
                raise ConfigError(f"--grid names {key!r} twice; give all its values in one item: {key}=v1,v2,...")
            values = []
            for part in _split_top_level(raw):
                if not part.strip():
                    raise ConfigError(f"--grid item {item!r} has an empty value; write {key}=v1,v2,...")
                try:
                    values.append(safe_load(part))
                except yaml.YAMLError as exc:
                    raise ConfigError(f"--grid item {item!r}: {part!r} is not valid YAML ({exc})") from None
            grid[key] = values
    for key, values in grid.items():
        if not key or not all(key.split(".")):
            raise ConfigError(f"--grid key {key!r} has an empty part; write key.sub=v1,v2")
        if key == "seed":
            raise ConfigError("sweep seeds with --seeds, not --grid seed=...")
        if not values:
            raise ConfigError(f"--grid {key}: no values")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ConfigError(f"--grid {key}: a value is given twice ({values})")
    return grid


def _fmt_value(v: Any) -> str:
    if isinstance(v, float) and v.is_integer():
        return str(int(v)) if abs(v) < 1e15 else repr(v)
    if isinstance(v, (list, tuple)):
        return "x".join(_fmt_value(x) for x in v)
    return str(v)


def _point_name(values: Mapping[str, Any]) -> str:
    """A folder name for a grid point: ``game.lambda_f=1__game.lambda_a=2`` (safe characters only)."""
    if not values:
        return "base"
    parts = [f"{k}={_fmt_value(v)}" for k, v in values.items()]
    return re.sub(r"[^A-Za-z0-9._=+-]", "_", "__".join(parts))


# -- the plan -------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepRun:
    """One runner call: a grid point and a seed.

    Attributes:
        point: the grid point's folder name (see :func:`plan_sweep`).
        values: the point's ``{key: value}``.
        seed: the run's ``seed``.
        out_dir: ``DIR/runs/<point>/seed<k>``.
        config: the validated configuration as plain data (what ``results.json`` records).
    """

    point: str
    values: dict[str, Any]
    seed: int
    out_dir: Path
    config: dict[str, Any] = field(repr=False)

    @property
    def label(self) -> str:
        return f"{self.point}/seed{self.seed}"


@dataclass
class SweepPlan:
    """The runs of a sweep (points × seeds) and where they go.

    Attributes:
        out: the sweep's directory.
        config_path: the base configuration file (``None`` if given as data).
        overrides: overrides applied to every run, before the grid's.
        grid: ``{key: [values]}``, in the order given (the first key is the heat map's rows).
        seeds: the seeds.
        runs: every run, grid points in product order (each with every sampled point, in the
            order drawn), seeds innermost.
        base: the configuration data with ``overrides`` applied, before the grid and the
            seed (saved in ``sweep.yaml``, so :func:`load_plan` does not need the file again).
        sample: the random search space, ``{key: "loguniform(0.1, 10)"}`` (empty: none; see
            :mod:`robustgame.sweeps.space`).
        num_samples: how many points were drawn from it (``None`` without a space).
        search_seed: the seed of the draw.
        sampled: the drawn points, ``[{key: value}]``, without repeats (only ``choice``
            spaces can repeat a point); ``sweep.yaml`` keeps them, so a resumed sweep runs
            exactly these.
    """

    out: Path
    config_path: str | None
    overrides: list[str]
    grid: dict[str, list[Any]]
    seeds: list[int]
    runs: list[SweepRun]
    base: dict[str, Any] = field(default_factory=dict, repr=False)
    sample: dict[str, str] = field(default_factory=dict)
    num_samples: int | None = None
    search_seed: int = 0
    sampled: list[dict[str, Any]] = field(default_factory=list)

    @property
    def points(self) -> list[tuple[str, dict[str, Any]]]:
        seen: dict[str, dict[str, Any]] = {}
        for r in self.runs:
            seen.setdefault(r.point, r.values)
        return list(seen.items())

    @property
    def base_config(self) -> dict[str, Any]:
        return self.runs[0].config if self.runs else {}

    def to_dict(self) -> dict[str, Any]:
        out = {"config_path": self.config_path, "overrides": list(self.overrides), "grid": self.grid,
               "seeds": list(self.seeds), "points": [p for p, _ in self.points],
               "n_runs": len(self.runs), "base": self.base}
        if self.sample:  # a grid-only sweep's sweep.yaml stays as it was
            out.update(sample=dict(self.sample), num_samples=self.num_samples, search_seed=self.search_seed,
                       sampled=[dict(p) for p in self.sampled])
        return out


def _plain(cfg: ExperimentConfig) -> dict[str, Any]:
    # as results.json stores it, so configurations compare equal after a round trip
    return json_round_trip(cfg.to_dict())


def _as_override(value: Any) -> str:
    """A grid value as the text of an override that reads back equal (``.inf`` for infinity,
    which JSON cannot write)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 30)
    return text.removesuffix("\n...\n").strip()


def _sampled(space: Mapping[str, Any], num_samples: int | None, search_seed: int,
             sampled: Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """The points of the random search: ``sampled`` as saved (checked against the space), else
    drawn; without repeats, in the order drawn."""
    if not space:
        if num_samples not in (None, 1) or sampled:
            raise ConfigError("--num-samples needs a search space: give --sample KEY=DIST:ARGS (e.g. "
                              "game.lambda_f=loguniform:0.1,10)")
        return []
    if sampled is None:
        points = sample_points(space, 1 if num_samples is None else num_samples, search_seed)
    else:
        points = [dict(p) for p in sampled]
        if not points or any(not isinstance(p, Mapping) or list(p) != list(space) for p in points):
            raise ConfigError(f"the saved sampled points do not match the search space {list(space)}")
    unique: dict[str, dict[str, Any]] = {}
    for p in points:
        unique.setdefault(json.dumps(p, sort_keys=True), p)
    return list(unique.values())


def plan_sweep(
    config: str | Path | Mapping[str, Any],
    seeds: str | Iterable[int],
    grid: Sequence[str] | Mapping[str, Sequence[Any]],
    out: str | Path,
    overrides: Sequence[str] = (),
    *,
    sample: Sequence[str] | Mapping[str, str] = (),
    num_samples: int | None = None,
    search_seed: int = 0,
    sampled: Sequence[Mapping[str, Any]] | None = None,
) -> SweepPlan:
    """Every point × seed as a validated configuration (errors surface here, before any run).

    The points are the grid's product, each combined with every point drawn from the random
    search space ``sample`` (one point without a space): a sampled point is a point like a
    grid point, run with every seed.

    Args:
        config: a YAML configuration file, or its contents as a mapping.
        seeds: see :func:`parse_seeds`; each run's top-level ``seed`` (which also seeds the
            dataset unless the dataset section sets its own ``seed``).
        grid: see :func:`parse_grid`; the sweep runs the Cartesian product of the values.
        out: the sweep's directory.
        overrides: ``key.sub=value`` applied to every run before the grid's values.
        sample: the random search space, ``["game.lambda_f=loguniform(0.1,10)", ...]`` (see
            :func:`~robustgame.sweeps.space.parse_space`).
        num_samples: how many points to draw from ``sample`` (default 1); repeated points
            (possible with ``choice`` alone) run once.
        search_seed: seeds the draw (:func:`~robustgame.sweeps.space.sample_points`).
        sampled: the points drawn before (from ``sweep.yaml``): used instead of drawing.

    Raises:
        ConfigError: a bad seed list, grid, search space, override or resulting configuration
            (with the point that produced it).
    """
    seed_list = parse_seeds(seeds)
    grid_d = parse_grid(grid)
    space = parse_space(sample)
    both = [k for k in space if k in grid_d]
    if both:
        raise ConfigError(f"{both[0]} is both on the grid (--grid) and sampled (--sample); keep one")
    points = _sampled(space, num_samples, search_seed, sampled)
    overrides = list(overrides)
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key == "seed":
            raise ConfigError("the sweep sets each run's seed from --seeds; remove the seed=... override")
        if key in grid_d:
            raise ConfigError(f"{key} is both swept (--grid) and overridden ({item}); keep one")
        if key in space:
            raise ConfigError(f"{key} is both sampled (--sample) and overridden ({item}); keep one")
    if isinstance(config, Mapping):
        data, config_path = dict(config), None
    else:  # the reader `robustgame run` uses: its `defaults:` composed relative to the file itself
        data, config_path = read_composed(config), str(config)
    base = apply_overrides(data, overrides)
    out = Path(out).absolute()  # workers need not share this process's working directory
    keys = list(grid_d)
    runs: list[SweepRun] = []
    names: dict[str, int] = {}
    for combo, drawn in itertools.product(itertools.product(*(grid_d[k] for k in keys)), points or [{}]):
        values = {**dict(zip(keys, combo)), **drawn}
        name = _point_name(values)
        if name in names:  # two values that differ only in characters the folder name drops
            names[name] += 1
            name = f"{name}__{names[name]}"
        else:
            names[name] = 0
        point_data = apply_overrides(base, [f"{k}={_as_override(v)}" for k, v in values.items()])
        for seed in seed_list:
            d = dict(point_data)
            d["seed"] = seed
            try:
                cfg = config_from_dict(d)
            except ConfigError as exc:
                raise ConfigError(f"{'point' if drawn else 'grid point'} {name}, seed {seed}: {exc}") from None
            runs.append(SweepRun(name, values, seed, out / "runs" / name / f"seed{seed}", _plain(cfg)))
    return SweepPlan(out, config_path, overrides, grid_d, seed_list, runs, json.loads(json.dumps(base)),
                     sample={k: d.text for k, d in space.items()}, num_samples=num_samples if space else None,
                     search_seed=search_seed, sampled=points)


def load_plan(out: str | Path) -> SweepPlan:
    """The plan of the sweep in ``out``, from its ``sweep.yaml`` (configuration, overrides,
    grid and seeds as they were started), so a sweep continues even after its configuration
    file has changed or moved."""
    path = Path(out) / _PLAN_FILE
    if not path.is_file():
        raise ConfigError(f"{path} does not exist: is {out} the --out directory of a sweep? "
                          f"(to start one, give a configuration file, --seeds and --grid)")
    saved = read_config_file(path)
    if not isinstance(saved.get("base"), Mapping):
        raise ConfigError(f"{path} does not hold a sweep's plan (no 'base' configuration); start it again "
                          f"with its configuration file")
    sample = saved.get("sample") or {}
    plan = plan_sweep(saved["base"], saved["seeds"], saved["grid"], out, sample=sample,
                      num_samples=saved.get("num_samples") if sample else None,
                      search_seed=int(saved.get("search_seed") or 0), sampled=saved.get("sampled") if sample else None)
    plan.config_path, plan.overrides = saved.get("config_path"), list(saved.get("overrides") or [])
    return plan


def plan_sweeps(
    configs: Sequence[str | Path],
    seeds: str | Iterable[int],
    grid: Sequence[str] | Mapping[str, Sequence[Any]],
    out: str | Path,
    overrides: Sequence[str] = (),
    **space: Any,
) -> list[SweepPlan]:
    """One plan per configuration file, each in ``out/<file name without .yaml>``.

    One file gives the plan of :func:`plan_sweep` in ``out`` itself. With several, the seeds,
    grid, search space (``space``: ``sample``, ``num_samples``, ``search_seed`` of
    :func:`plan_sweep`; the same seed draws the same points for each) and overrides apply to
    each, and ``out/sweeps.yaml`` lists the folders so that
    :func:`load_plans` finds them again. Every plan is checked before any is written.

    Raises:
        ConfigError: two files with the same name, or what :func:`plan_sweep` raises (with
            the file it came from).
    """
    configs = [Path(c) for c in configs]
    if len(configs) == 1:
        return [plan_sweep(configs[0], seeds, grid, out, overrides, **space)]
    names = [c.name.removesuffix(".yml").removesuffix(".yaml") for c in configs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"two configuration files are named {twice[0]!r}: each sweeps into --out/<file name>, "
                          f"so give them different names")
    out = Path(out)
    if (out / PLAN_FILE).is_file():
        raise ConfigError(f"{out} holds the sweep of one configuration; give several configurations another --out")
    plans = []
    for path, name in zip(configs, names):
        try:
            plans.append(plan_sweep(path, seeds, grid, out / name, overrides, **space))
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / GROUP_FILE, yaml.safe_dump({"sweeps": names}))
    return plans


def load_plans(out: str | Path) -> list[SweepPlan]:
    """The plans of the sweep(s) in ``out``: one (``out/sweep.yaml``) or several started
    together (``out/sweeps.yaml``, see :func:`plan_sweeps`)."""
    out = Path(out)
    group = out / GROUP_FILE
    if not (out / PLAN_FILE).is_file() and group.is_file():
        names = read_config_file(group).get("sweeps")
        if not isinstance(names, list) or not all(isinstance(n, str) and n and "/" not in n and n not in (".", "..")
                                                  for n in names):
            raise ConfigError(f"{group} must list the sweeps' folder names under 'sweeps'")
        return [load_plan(out / n) for n in names]
    return [load_plan(out)]


# -- the state of one run on disk ------------------------------------------------------------
def run_state(out_dir: str | Path, config: Mapping[str, Any] | None = None) -> str:
    """What a run folder holds: ``"finished"``, ``"failed"``, ``"resumable"`` or ``"new"``
    (see :meth:`RunDir.state <robustgame.runner.rundir.RunDir.state>`).

    Raises:
        RunFolderError: the folder holds a run of another configuration (a different sweep in
            the same ``DIR``): choose another ``--out``, or delete the folder.
    """
    return RunDir(out_dir).state(config)


def is_finished(out_dir: str | Path, config: Mapping[str, Any] | None = None) -> bool:
    """Whether ``out_dir`` holds a complete ``results.json`` (of ``config``, if given)."""
    try:
        return run_state(out_dir, config) == "finished"
    except RobustGameError:
        return False


def _clear(out: Path) -> None:
    """Remove what an unusable earlier attempt left (a failure, a half-started run); never the
    folder of a run that a live process holds."""
    holder = RunDir(out).holder()
    if holder is not None:
        raise RunLockedError(f"{out} is in use by {holder}; is another sweep running in the same DIR?")
    if out.is_dir():
        shutil.rmtree(out)


