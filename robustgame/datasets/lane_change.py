"""Two-car lane-swap interactions from a driving simulator (design §4, paper §IV-C).

The paper's 1105 human-human trials are not public. This dataset generates the same kind of
interaction with highway-env's models of human drivers (IDM car following, MOBIL lane
changes): two cars on a straight two-lane road, each starting in the other's goal lane,
with randomised positions, gaps, speeds and driver parameters, so that both orders (ego
first, other first) and both roles (who yields) occur. The simulator, its two behaviours
(``"stock"`` and the default ``"negotiate"``) and every parameter range are described in
:mod:`robustgame.datasets._highway_sim`; the recipe and its measurements are in the project's
research notes on lane-change data.

Samples. Both cars' ``[px, py, vx, vy]`` are recorded every ``dt`` = 0.1 s for 10 s (m, m/s;
x forward, y to the left); lane changes are allowed after a 2 s lead-in. One window per trial:

* ``history`` ``[N, 20, 8]``: ego px, py, vx, vy, then the other car's px, py, vx, vy;
* ``future``  ``[N, 20, 4]``: the ego car's next 20 states;
* ``x0``      ``[N, 4]``:     the ego state at the last history step (the controller starts
  there; ``future[:, 0]`` is one step later);
* px is measured from the ego's px at the last history step (the road is translation
  invariant, and absolute positions would grow with the window's start time), py from the
  centre of the ego's starting lane: the ego goes from py = 0 to -4 m, the other car from
  -4 m to 0 (``relative_x=False`` keeps the simulator's px).

Alignment: the window is placed so that the ego crosses the lane midline ``k`` steps into
the future, k uniform on ``crossing_step`` = (3, 17), narrowed where needed so that the other
car's crossing falls inside the 40-step window too (``both_in_window``; the paper's windows
hold the whole swap), and clipped where the trial is too short. The ego's manoeuvre is
therefore partly in the history and partly in the future. :meth:`LaneChangeDataset.summary`
reports the shares of windows where each car's lane change falls inside the window.

A trial is kept only if neither car crashed, both completed their lane change within the
trial, the ego's midline crossing lies inside the future (``require_ego_lc_in_future``; it
can fall outside only when the crossing comes less than H steps after the start), and the
window passes the speed filter: ``"train"``, ``"test"`` and ``"extra"`` keep
windows where every |vx|, |vy| of both cars is <= ``v_max`` = 35 m/s; ``"ood"`` is simulated
in the fast regime and keeps windows where every vx of both cars is > 35 m/s (a covariate
shift: same drivers, higher speeds). Trials are drawn until each split has its size.

Reproducibility and cost: trial ``i`` of split ``s`` uses seeds derived from
``(seed, "lane_change", s, i)``, so the data do not depend on ``workers`` or on the order
splits are generated in. Generating the 500 training windows took 38-94 s on one (shared)
core of a 2-core machine, about 98 % of negotiate trials and 60 % of stock trials being kept
(benchmarks/results/datasets.md);
splits are cached on disk keyed by every parameter (and the highway-env version), with the
training normalisation statistics beside them (:mod:`robustgame.datasets.cache`).
"""

from __future__ import annotations

from importlib import metadata as _metadata
from typing import Any, Mapping, Sequence

import numpy as np

from robustgame.datasets.base import DatasetInfo, ForecastDataset, check_size, split_seed
from robustgame.errors import ConfigError
from robustgame.registry import register

__all__ = ["LaneChangeDataset", "crossing_step", "cut_window", "CHANNEL_NAMES", "LANE_WIDTH"]

#: bump when the generated data change for the same parameters (invalidates disk caches)
GENERATOR_VERSION = 2
LANE_WIDTH = 4.0
CHANNEL_NAMES = ["ego_px", "ego_py", "ego_vx", "ego_vy", "other_px", "other_py", "other_vx", "other_vy"]

_DEFAULT_REGIMES = {
    "in": {"v_init": [22.0, 32.0], "v0": [23.0, 33.0], "v_cap": 35.0},
    "ood": {"v_init": [37.0, 44.0], "v0": [38.0, 45.0], "v_cap": 48.0},
}


def crossing_step(py: np.ndarray, midline: float, increasing: bool) -> int | None:
    """First index where ``py`` is past ``midline`` (going up if ``increasing``), or ``None``."""
    past = py > midline if increasing else py < midline
    idx = np.flatnonzero(past)
    return int(idx[0]) if idx.size else None


def cut_window(states: np.ndarray, start: int, history_len: int, horizon: int, lane_centre: float = 0.0,
               relative_x: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sample from a pair's states.

    Args:
        states: ``[2, T, 4]`` ego and other ``[px, py, vx, vy]`` (x forward, y left).
        start: index of the window's first history step.
        lane_centre: py of the centre of the ego's starting lane (subtracted from both cars).
        relative_x: measure px from the ego's px at the last history step.

    Returns:
        ``history [H, 8]``, ``future [F, 4]``, ``x0 [4]``.
    """
    win = np.array(states[:, start:start + history_len + horizon], dtype=np.float64)
    if win.shape[1] != history_len + horizon:
        raise ValueError(f"window [{start}, {start + history_len + horizon}) does not fit {states.shape[1]} steps")
    win[..., 1] -= lane_centre
    if relative_x:
        win[..., 0] -= win[0, history_len - 1, 0]
    history = np.concatenate([win[0, :history_len], win[1, :history_len]], axis=-1)
    future = win[0, history_len:]
    return history, future, win[0, history_len - 1].copy()


def _pair(r, name: str) -> list[float]:
    try:
        lo, hi = (float(v) for v in r)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (low, high), got {r!r}.") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
        raise ConfigError(f"{name} must be a pair 0 <= low <= high, got {r!r}.")
    return [lo, hi]


@register("dataset", "lane_change")
class LaneChangeDataset(ForecastDataset):
    """Simulated two-car lane swaps (module docstring).

    Args:
        seed, dtype, cache_dir, cache: see :class:`~robustgame.datasets.base.ForecastDataset`.
        n_train, n_test, n_ood: split sizes (500, 100, 100).
        n_extra: size of the Data Added pool (default: ``n_train``).
        behaviour: ``"negotiate"`` (default: yield/assert rule + minimum-jerk lateral
            reference) or ``"stock"`` (highway-env's IDM/MOBIL and P-controller, randomised).
        history_len, horizon: H, F (20, 20).
        dt: seconds between recorded steps (0.1); ``sim_hz``: simulation rate (20).
        trial_seconds: length of each simulated trial (10 s, the lead-in included).
        lead_in_seconds: no lane change is allowed during the first seconds of a trial (2 s).
        crossing_step: (lo, hi): the ego crosses the lane midline this many steps into the future.
        v_max: the speed threshold between in-distribution and OoD (35 m/s).
        regimes: overrides of the speed regimes ``{"in": {...}, "ood": {...}}`` with keys
            ``v_init``, ``v0`` (ranges, m/s) and ``v_cap`` (m/s).
        relative_x: px from the ego's px at the last history step (True).
        require_ego_lc_in_future: drop trials whose ego crosses the midline so early (or late)
            that no window puts the crossing inside the future (True).
        both_in_window: where the lag between the two crossings allows, draw the ego's crossing
            step so that the other car's crossing is inside the window too (True).
        workers: processes used for simulation (1; trials are independent, so 2 cores give
            close to 2x).
        max_trials: give up on a split after this many trials (default 5·n + 100).
        progress: show a tqdm progress bar while simulating (also off where progress is off
            globally: :func:`robustgame.runner.progress.set_progress`).
    """

    name = "lane_change"

    def __init__(self, seed: int = 0, dtype="float32", cache_dir=None, cache: bool = True, *,
                 n_train: int = 500, n_test: int = 100, n_ood: int = 100, n_extra: int | None = None,
                 behaviour: str = "negotiate", history_len: int = 20, horizon: int = 20, dt: float = 0.1,
                 sim_hz: int = 20, trial_seconds: float = 10.0, lead_in_seconds: float = 2.0,
                 crossing_step: Sequence[int] = (3, 17),
                 v_max: float = 35.0, regimes: Mapping[str, Mapping[str, Any]] | None = None,
                 relative_x: bool = True, require_ego_lc_in_future: bool = True, both_in_window: bool = True,
                 workers: int = 1,
                 max_trials: int | None = None,
                 progress: bool = True) -> None:
        super().__init__(seed=seed, dtype=dtype, cache_dir=cache_dir, cache=cache)
        sizes = {"train": n_train, "test": n_test, "ood": n_ood, "extra": n_train if n_extra is None else n_extra}
        self.sizes = {k: check_size(f"n_{k}", v) for k, v in sizes.items()}
        if behaviour not in ("negotiate", "stock"):
            raise ConfigError(f"behaviour must be 'negotiate' or 'stock', got {behaviour!r}.")
        self.behaviour = behaviour
        for nm, v in (("history_len", history_len), ("horizon", horizon), ("sim_hz", sim_hz), ("workers", workers)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"{nm} must be a positive integer, got {v!r}.")
        self.history_len, self.horizon, self.sim_hz, self.workers = (int(history_len), int(horizon), int(sim_hz),
                                                                     int(workers))
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt must be positive, got {dt!r}.")
        sub = dt * sim_hz
        if abs(sub - round(sub)) > 1e-9 or round(sub) < 1:
            raise ConfigError(f"dt = {dt} s must be a whole number of simulation steps of 1/sim_hz = {1 / sim_hz} s.")
        self.dt = float(dt)
        self.n_record = int(round(trial_seconds / dt))
        if not (np.isfinite(lead_in_seconds) and 0 <= lead_in_seconds < trial_seconds):
            raise ConfigError(f"lead_in_seconds must be in [0, trial_seconds), got {lead_in_seconds!r}.")
        self.lead_in = float(lead_in_seconds)
        if self.n_record < self.history_len + self.horizon:
            raise ConfigError(f"trial_seconds = {trial_seconds} gives {self.n_record} steps, fewer than "
                              f"H + F = {self.history_len + self.horizon}.")
        lo, hi = (int(v) for v in crossing_step)
        if not (-self.history_len <= lo <= hi < self.horizon):
            raise ConfigError(f"crossing_step must satisfy -history_len <= lo <= hi < horizon, got {crossing_step!r}.")
        self.crossing_step = (lo, hi)
        if not (np.isfinite(v_max) and v_max > 0):
            raise ConfigError(f"v_max must be positive, got {v_max!r}.")
        self.v_max = float(v_max)
        merged = {k: dict(v) for k, v in _DEFAULT_REGIMES.items()}
        for k, v in (regimes or {}).items():
            if k not in merged:
                raise ConfigError(f"regimes has an unknown key {k!r}; use 'in' and/or 'ood'.")
            unknown = set(v) - {"v_init", "v0", "v_cap"}
            if unknown:
                raise ConfigError(f"regimes[{k!r}] has unknown keys {sorted(unknown)}; accepted: v_init, v0, v_cap.")
            merged[k].update(v)
        for k, r in merged.items():
            r["v_init"] = _pair(r["v_init"], f"regimes[{k!r}]['v_init']")
            r["v0"] = _pair(r["v0"], f"regimes[{k!r}]['v0']")
            r["v_cap"] = float(r["v_cap"])
        self.regimes = merged
        self.relative_x = bool(relative_x)
        self.require_ego_lc_in_future = bool(require_ego_lc_in_future)
        self.both_in_window = bool(both_in_window)
        self.max_trials = max_trials
        self.progress = bool(progress)
        self.split_names = ("train", "test", "ood", "extra")

    @property
    def info(self) -> DatasetInfo:
        return DatasetInfo(history_len=self.history_len, in_channels=8, horizon=self.horizon, out_channels=4,
                           state_dim=4, adversary_channels=[4, 5, 6, 7], channel_names=list(CHANNEL_NAMES),
                           dt=self.dt, future_channel_names=list(CHANNEL_NAMES[:4]), ego_channels=[0, 1, 2, 3])

    def _regime_name(self, split: str) -> str:
        return "ood" if split == "ood" else "in"

    def _cache_params(self, split: str) -> dict[str, Any]:
        try:
            hv = _metadata.version("highway-env")
        except _metadata.PackageNotFoundError:  # pragma: no cover
            hv = "unknown"
        return {"version": GENERATOR_VERSION, "highway_env": hv, "seed": self.seed, "n": self.sizes[split],
                "behaviour": self.behaviour, "regime": self.regimes[self._regime_name(split)],
                "H": self.history_len, "F": self.horizon, "dt": self.dt, "sim_hz": self.sim_hz,
                "n_record": self.n_record, "lead_in": self.lead_in, "crossing_step": list(self.crossing_step),
                "v_max": self.v_max,
                "relative_x": self.relative_x, "require_ego_lc_in_future": self.require_ego_lc_in_future,
                "both_in_window": self.both_in_window,
                "max_trials": self.max_trials}

    # -- generation ----------------------------------------------------------------------------
    def _trial_seeds(self, split: str, trial: int) -> tuple[int, np.random.Generator]:
        ss = split_seed(self.seed, "lane_change", split, trial)
        sim_seed, window_seed = ss.generate_state(2)
        return int(sim_seed), np.random.default_rng(int(window_seed))

    def _window(self, split: str, trial: int, result: Mapping[str, Any]) -> tuple[str, dict | None]:
        """(``"ok"`` or the reason for rejection, the sample)."""
        if result["crashed"]:
            return "crashed", None
        S = result["states"]
        half = -LANE_WIDTH / 2
        c_ego = crossing_step(S[0, :, 1], half, increasing=False)
        c_oth = crossing_step(S[1, :, 1], half, increasing=True)
        done_ego = c_ego is not None and np.any(np.abs(S[0, c_ego:, 1] + LANE_WIDTH) < 0.2)
        done_oth = c_oth is not None and np.any(np.abs(S[1, c_oth:, 1]) < 0.2)
        if not (done_ego and done_oth):
            return "incomplete", None
        _, rng = self._trial_seeds(split, trial)
        H, F = self.history_len, self.horizon
        lo, hi = self.crossing_step
        if self.both_in_window:
            # narrow the ego's crossing step so the other car's crossing also lands in the window
            # (when the lag between the two allows it), as in the paper's whole-swap windows
            lag = c_oth - c_ego
            hi_both, lo_both = min(hi, F - 1 - lag), max(lo, -lag - H)
            if lo_both <= hi_both:
                lo, hi = lo_both, hi_both
        k = int(rng.integers(lo, hi + 1))
        start = int(np.clip(c_ego - H - k, 0, S.shape[1] - H - F))
        if self.require_ego_lc_in_future and not 0 <= c_ego - start - H < F:
            return "ego_lc_outside", None  # the ego changed lanes too early or too late to centre it
        win = S[:, start:start + H + F]
        if split == "ood":
            if not win[..., 2].min() > self.v_max:
                return "speed", None
        elif not np.abs(win[..., 2:]).max() <= self.v_max:
            return "speed", None
        hist, fut, x0 = cut_window(S, start, H, F, lane_centre=0.0, relative_x=self.relative_x)
        return "ok", {"history": hist, "future": fut, "x0": x0, "trial": trial, "start": start,
                      "ego_cross": c_ego - start - H, "other_cross": c_oth - start - H,
                      "ego_first": c_ego < c_oth, "ego_yields": result["ego_yields"],
                      "vx_min": float(win[..., 2].min()), "vx_max": float(win[..., 2].max()),
                      "vy_absmax": float(np.abs(win[..., 3]).max())}

    def _generate(self, split: str) -> dict[str, np.ndarray]:
        from robustgame._optional import require
        from robustgame._progress import progress_bar

        require("highway_env", "the lane_change dataset")
        from robustgame.datasets import _highway_sim as sim

        n = self.sizes[split]
        max_trials = self.max_trials if self.max_trials is not None else 5 * n + 100
        regime = self.regimes[self._regime_name(split)]
        args = (regime, self.behaviour, None, self.n_record, self.dt, self.sim_hz, self.lead_in)
        chunk = 16
        samples: list[dict] = []
        reasons = {"crashed": 0, "incomplete": 0, "ego_lc_outside": 0, "speed": 0}
        trial = 0
        pool = None
        if self.workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            # fork where available: a spawned worker would re-import torch (via the robustgame
            # package) and highway-env, seconds per worker. The children only run numpy and
            # highway-env code, never torch, so torch's thread pools in the parent do no harm.
            method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context(method))
        # off with progress=False here, or everywhere with the CLI's --no-progress (set_progress(False))
        bar = progress_bar(total=n, desc=f"lane_change {split}", unit="window", disable=not self.progress,
                           leave=True)
        try:
            while len(samples) < n:
                if trial >= max_trials:
                    raise ConfigError(
                        f"lane_change split {split!r}: only {len(samples)} of {n} windows after {trial} trials "
                        f"(rejected: {reasons}). The speed regime or behaviour rarely gives complete swaps "
                        f"inside the speed filter; raise max_trials or change regimes/behaviour.")
                n_chunks = self.workers
                batches = []
                for _ in range(n_chunks):
                    # no bigger than what is still missing: most trials are kept, so little is wasted
                    size = min(chunk, max(1, n - len(samples)), max_trials - trial)
                    if size <= 0:
                        break
                    batches.append(list(range(trial, trial + size)))
                    trial += size
                seeds = [[self._trial_seeds(split, t)[0] for t in b] for b in batches]
                if pool is None:
                    results = [sim.simulate_many(s, *args) for s in seeds]
                else:
                    results = list(pool.map(sim.simulate_many, seeds, *[[a] * len(seeds) for a in args]))
                for b, res in zip(batches, results):
                    for t, r in zip(b, res):
                        if len(samples) == n:
                            break
                        why, sample = self._window(split, t, r)
                        if sample is None:
                            reasons[why] += 1
                        else:
                            samples.append(sample)
                            bar.update(1)
                n_trials = samples[-1]["trial"] + 1 if len(samples) == n else trial
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown()
        out = {k: np.stack([s[k] for s in samples]) for k in ("history", "future", "x0")}
        for k in ("trial", "start", "ego_cross", "other_cross", "ego_first", "ego_yields", "vx_min", "vx_max",
                  "vy_absmax"):
            out[f"meta_{k}"] = np.asarray([s[k] for s in samples])
        # rejections counted over the trials up to the last accepted one
        out["meta_n_trials"] = np.asarray(n_trials)
        for k, v in reasons.items():
            out[f"meta_rejected_{k}"] = np.asarray(v)
        return out

    # -- reporting -----------------------------------------------------------------------------
    def summary(self, split: str) -> dict[str, Any]:
        """Sizes, speed ranges and lane-change statistics of a split (generates it if needed).

        ``ego_lc_in_future``: share of windows whose ego crosses the lane midline within the
        future; ``other_lc_in_window``: share whose other car crosses within history or future;
        ``ego_first``: the ego changes lanes before the other car; ``ego_yields``: the ego was
        the yielder (negotiate behaviour).
        """
        m = self.metadata(split)
        td = self.split(split)
        H, F = self.history_len, self.horizon
        n_trials = int(m["n_trials"])
        ego_in = (m["ego_cross"] >= 0) & (m["ego_cross"] < F)
        oth_in = (m["other_cross"] >= -H) & (m["other_cross"] < F)
        v = np.concatenate([td["history"][..., [2, 6]].double().numpy().ravel(),
                            td["future"][..., 2].double().numpy().ravel()])
        vy = np.concatenate([td["history"][..., [3, 7]].double().numpy().ravel(),
                             td["future"][..., 3].double().numpy().ravel()])
        return {
            "split": split, "n": int(td.batch_size[0]), "n_trials": n_trials,
            "acceptance": td.batch_size[0] / max(n_trials, 1),
            "rejected_crashed": int(m["rejected_crashed"]), "rejected_incomplete": int(m["rejected_incomplete"]),
            "rejected_ego_lc_outside": int(m["rejected_ego_lc_outside"]), "rejected_speed": int(m["rejected_speed"]),
            "vx_range": [float(v.min()), float(v.max())], "vy_absmax": float(np.abs(vy).max()),
            "ego_lc_in_future": float(ego_in.mean()), "other_lc_in_window": float(oth_in.mean()),
            "both_lc_in_window": float((ego_in & oth_in).mean()), "ego_first": float(m["ego_first"].mean()),
            "ego_yields": float(m["ego_yields"].mean()),
            "generation_seconds": float(m["generation_seconds"]),
        }
