"""Series tracking as a batched torchrl environment: the MPC problem run closed-loop.

Each episode replays one long series s_0..s_{T-1} ``[T, p]`` (T ≥ H + F + K). At step
k = 0..K-1 the agent observes

* ``"history"`` ``[N, H, p]``: s_k..s_{k+H-1}, the last H values (what a forecaster reads);
* ``"x0"`` ``[N, n]``: the current state x_k (named as the controller's initial state, since
  every step re-plans from it);
* ``"future"`` ``[N, F, q]``: the true next F values s_{k+H}..s_{k+H+F-1} of the reference
  channels. Privileged: a forecaster must not read it; it is there for the perfect forecaster
  (:class:`~robustgame.envs.policy.TrueFuture`) and for attacks that need the truth;

applies ``"action"`` u_k ``[N, m]`` and moves by the controller's own dynamics

    x_{k+1} = A x_k + B u_k + E r_{k+1},     r_{k+1} = s_{k+H}  (reference channels)

with reward −[(C x_{k+1} − r_{k+1})ᵀ Q (C x_{k+1} − r_{k+1}) + u_kᵀ R u_k] (Q_F instead of Q at
the last step). So step 0 sees exactly a dataset sample (history s_0..s_{H-1}, future
s_H..s_{H+F-1}), and with K = F the episode cost of a fixed plan is J^C of that plan
(:meth:`~robustgame.controllers.problem.MPCProblem.control_cost`). Every episode lasts K
steps and then is ``truncated`` (a time limit, never ``terminated``).

Controls are saturated at [u_min, u_max] (actuators cannot exceed their limits; an MPC plan
already respects them up to solver tolerance). State bounds are not enforced: they are the
controller's constraints, not the plant's.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from robustgame import keys
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem
from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["SeriesTrackingEnv"]

#: the step counter k [N, 1] and the bank row each episode replays [N] (env state, observed)
STEP = "step"
EPISODE = "episode"


class SeriesTrackingEnv(EnvBase):
    """Receding-horizon tracking of replayed series (module docstring), ``batch_size=[N]``.

    Args:
        problem: an :class:`~robustgame.controllers.problem.MPCProblem` or a controller (its
            ``problem``): the plant's (A, B, C, E), the weights Q, Q_F, R and the control box.
        series: ``[M, T, p]`` the bank of series (physical units), T ≥ H + F + K.
        x0: ``[M, n]`` (or ``[n]``, shared) initial state of each series.
        history_len: H.
        steps: K, steps per episode (default: the most the series allow, T − H − F).
        horizon: F, the length of the ``"future"`` window (default: the problem's horizon).
        reference_channels: the q series channels the output C x tracks (default: all; then
            p must equal q). Lane-change-like data track a subset (the dataset's ``ego_channels``).
        batch_size: N episodes run at once. Default M: episode i replays series i at every
            reset (deterministic). With N < M (or ``shuffle=True``), each reset draws N rows of
            the bank without replacement from the env's generator (:meth:`set_seed`).
        shuffle: draw rows at random even when N = M.
        seed: seed of the generator (default 0).
        dtype: floating dtype of the observations and rewards (default: the series').
        device: torch device (default: the series').
    """

    def __init__(
        self,
        problem: MPCProblem | ControllerBase,
        series: Tensor,
        x0: Tensor,
        history_len: int,
        steps: int | None = None,
        *,
        horizon: int | None = None,
        reference_channels: Sequence[int] | None = None,
        batch_size: int | None = None,
        shuffle: bool = False,
        seed: int = 0,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if isinstance(problem, ControllerBase):
            problem = problem.problem
        if not isinstance(problem, MPCProblem):
            raise InvalidInputError(f"problem must be an MPCProblem or a controller, got {type(problem).__name__}")
        series = torch.as_tensor(series)
        if series.ndim != 3 or not series.is_floating_point():
            raise ShapeError(f"series must be a floating tensor [M, T, p], got {series.dtype} {list(series.shape)}")
        dtype = dtype or series.dtype
        device = torch.device(device) if device is not None else series.device
        M, T, p = series.shape
        H = _positive("history_len", history_len)
        F = problem.horizon if horizon is None else _positive("horizon", horizon)
        K = T - H - F if steps is None else _positive("steps", steps)
        if K < 1 or T < H + F + K:
            raise ShapeError(f"series has T = {T} steps; {K} closed-loop steps with history_len H = {H} and "
                             f"horizon F = {F} need T >= H + F + K = {H + F + max(K, 1)}; draw longer series or "
                             f"take fewer steps")
        chans = list(range(p)) if reference_channels is None else [int(c) for c in reference_channels]
        if len(chans) != problem.q or not all(0 <= c < p for c in chans):
            raise ShapeError(f"reference_channels {chans} must name q = {problem.q} (rows of C) of the series' p = {p} "
                             f"channels; pass reference_channels (e.g. the dataset's ego_channels)")
        x0 = torch.as_tensor(x0).to(device=device, dtype=dtype)
        if x0.ndim == 1:
            x0 = x0.expand(M, -1)
        if x0.shape != (M, problem.n):
            raise ShapeError(f"x0 must be [M, n] = [{M}, {problem.n}] (one state per series) or [n], "
                             f"got {list(x0.shape)}")
        for t, name in ((series, "series"), (x0, "x0")):
            if not torch.isfinite(t).all():
                raise InvalidInputError(f"{name} contains NaN or inf; clean or drop those rows")
        N = M if batch_size is None else _positive("batch_size", batch_size)
        if N > M:
            raise InvalidInputError(f"batch_size {N} exceeds the {M} series in the bank; pass more series")
        super().__init__(device=device, batch_size=torch.Size([N]))
        self.problem = problem.to(dtype=dtype, device=device)
        self.series = series.to(device=device, dtype=dtype)
        self.x_init = x0.contiguous()
        self.history_len, self.horizon, self.steps = H, F, K
        self.reference_channels = torch.tensor(chans, device=device)
        self.shuffle = bool(shuffle) or N < M
        self._dtype = dtype
        self._make_specs(N, p)
        self._has_reset = False  # step() before the first reset() is refused
        self.set_seed(seed)

    # -- specs --------------------------------------------------------------------------
    def _make_specs(self, N: int, p: int) -> None:
        pr, d, dev = self.problem, self._dtype, self.device
        H, F, K = self.history_len, self.horizon, self.steps
        self.observation_spec = Composite(
            {
                keys.HISTORY: Unbounded(shape=(N, H, p), dtype=d, device=dev),
                keys.FUTURE: Unbounded(shape=(N, F, pr.q), dtype=d, device=dev),
                keys.X0: Unbounded(shape=(N, pr.n), dtype=d, device=dev),
                STEP: Bounded(low=0, high=K, shape=(N, 1), dtype=torch.int64, device=dev),
                EPISODE: Bounded(low=0, high=self.series.shape[0] - 1, shape=(N,), dtype=torch.int64, device=dev),
            },
            shape=(N,),
        )
        if torch.isfinite(pr.u_min).all() and torch.isfinite(pr.u_max).all():
            self.action_spec = Bounded(low=pr.u_min.expand(N, -1), high=pr.u_max.expand(N, -1),
                                       shape=(N, pr.m), dtype=d, device=dev)
        else:  # a half-open box is not a Bounded spec; saturation still applies in _step
            self.action_spec = Unbounded(shape=(N, pr.m), dtype=d, device=dev)
        self.reward_spec = Unbounded(shape=(N, 1), dtype=d, device=dev)
        self.done_spec = Composite(
            {k: Bounded(low=0, high=1, shape=(N, 1), dtype=torch.bool, device=dev)
             for k in ("done", "terminated", "truncated")},
            shape=(N,),
        )

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seed the generator that draws each reset's bank rows; returns the next seed (torchrl's
        contract). ``seed`` must be ``None`` (seed 0) or an integer in [0, 2**64).

        Raises:
            InvalidInputError: a seed that is not such an integer (a string, a float, a bool,
                a negative or too large number).
        """
        return super().set_seed(_check_seed(seed), static_seed)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator(device=self.device)
        self.rng.manual_seed(0 if seed is None else _check_seed(seed))

    # -- the dynamics ---------------------------------------------------------------------
    def _observe(self, episode: Tensor, step: Tensor, x: Tensor) -> TensorDict:
        H, F = self.history_len, self.horizon
        rows = episode[:, None]
        start = step  # [N, 1]
        history = self.series[rows, start + torch.arange(H, device=self.device)]
        future = self.series[rows, start + H + torch.arange(F, device=self.device)]
        future = future.index_select(-1, self.reference_channels)
        return TensorDict({keys.HISTORY: history, keys.FUTURE: future, keys.X0: x, STEP: step.clone(),
                           EPISODE: episode}, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        N, M = self.batch_size[0], self.series.shape[0]
        if self.shuffle:
            episode = torch.randperm(M, generator=self.rng, device=self.device)[:N]
        else:
            episode = torch.arange(N, device=self.device)
        step = torch.zeros(N, 1, dtype=torch.int64, device=self.device)
        x = self.x_init[episode]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None and tensordict.get(EPISODE, None) is not None:  # partial reset: keep the other rows
            keep = ~mask.reshape(N)
            episode = torch.where(keep, tensordict.get(EPISODE), episode)
            step = torch.where(keep[:, None], tensordict.get(STEP), step)
            x = torch.where(keep[:, None], tensordict.get(keys.X0), x)
        out = self._observe(episode, step, x)
        false = torch.zeros(N, 1, dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        self._has_reset = True
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        pr = self.problem
        x, k, episode, u = self._checked_step_input(tensordict)
        u = u.to(self._dtype)
        u = torch.maximum(torch.minimum(u, pr.u_max), pr.u_min)  # saturation
        r = self.series[episode, (k[:, 0] + self.history_len)].index_select(-1, self.reference_channels)
        x_next = x @ pr.A.T + u @ pr.B.T + r @ pr.E.T
        err = x_next @ pr.C.T - r
        last = (k + 1) >= self.steps  # [N, 1]
        track = torch.where(last[:, 0], _quad(err, pr.Qf), _quad(err, pr.Q))
        cost = track + _quad(u, pr.R)
        out = self._observe(episode, k + 1, x_next)
        out.update({"reward": -cost[:, None], "done": last, "truncated": last.clone(),
                    "terminated": torch.zeros_like(last)})
        return out


    def _checked_step_input(self, td: TensorDictBase) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(x, k, episode, action)`` of a step's tensordict, checked: the env was reset, the
        state entries reset() wrote are there, and the action is a finite ``[N, m]`` tensor."""
        N, m = self.batch_size[0], self.problem.m
        if not self._has_reset:
            raise InvalidInputError("step() before reset(): the environment has no episode to step yet; call "
                                    "td = env.reset() first and pass td (with an 'action') to step(), or use "
                                    "env.rollout(steps, policy)")
        state = {name: td.get(name, None) for name in (keys.X0, STEP, EPISODE)}
        missing = [name for name, v in state.items() if v is None]
        if missing:
            raise InvalidInputError(f"step() got a tensordict without {missing}, the state entries reset() writes; "
                                    f"pass the tensordict that reset() (or the previous step's 'next') returned")
        x, k, episode = state[keys.X0], state[STEP], state[EPISODE]
        u = td.get("action", None)
        if u is None:
            raise InvalidInputError(f"step() needs an 'action' [N, m] = [{N}, {m}] in the tensordict (a policy "
                                    f"writes it; env.rand_action(td) draws one from env.action_spec)")
        if not isinstance(u, Tensor) or u.is_complex() or tuple(u.shape) != (N, m):
            got = list(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ShapeError(f"the action must be a real tensor [N, m] = [{N}, {m}] (one control of the m = {m} "
                             f"inputs for each of the N = {N} episodes, as env.action_spec), got "
                             f"{'a complex tensor ' if isinstance(u, Tensor) and u.is_complex() else ''}{got}")
        if tuple(x.shape) != (N, self.problem.n) or tuple(k.shape) != (N, 1) or tuple(episode.shape) != (N,):
            raise ShapeError(f"the state entries must be x0 [{N}, {self.problem.n}], step [{N}, 1] and episode "
                             f"[{N}], got {list(x.shape)}, {list(k.shape)} and {list(episode.shape)}; pass the "
                             f"tensordict that reset() returned")
        u_bad = ~torch.isfinite(u).all(dim=1) if u.is_floating_point() else torch.zeros(N, dtype=torch.bool,
                                                                                          device=u.device)
        flags = torch.stack([(k >= self.steps).any(), (k < 0).any(),
                             ((episode < 0) | (episode >= self.series.shape[0])).any(),
                             ~torch.isfinite(x).all(), u_bad.any()]).tolist()  # one device sync
        if flags[0]:
            raise InvalidInputError(f"step() after the episode's last step ({self.steps} steps); call reset() first")
        if flags[1] or flags[2]:
            raise InvalidInputError(f"the tensordict's 'step' must lie in [0, {self.steps}) and 'episode' in "
                                    f"[0, {self.series.shape[0]}) (rows of the bank); pass the tensordict that "
                                    f"reset() returned")
        if flags[3]:
            raise InvalidInputError("the state 'x0' contains NaN or inf; pass the tensordict that reset() returned")
        if flags[4]:
            rows = u_bad.nonzero().flatten().tolist()
            raise InvalidInputError(f"the action contains NaN or inf in episode row(s) {rows[:10]}"
                                    f"{' ...' if len(rows) > 10 else ''}; the plant takes finite controls only: "
                                    f"check the policy (forecaster and controller) that produced it")
        return x, k, episode, u


def _check_seed(seed) -> int | None:
    """``seed`` as an ``int`` in [0, 2**64), or ``None``; else an :class:`InvalidInputError`."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
        raise InvalidInputError(f"seed must be None or an integer in [0, 2**64), got {seed!r}; pass e.g. "
                                f"env.set_seed(0)")
    return int(seed)


def _quad(v: Tensor, M: Tensor) -> Tensor:
    """vᵀ M v per row: ``[N, d] -> [N]``."""
    return torch.einsum("ni,ij,nj->n", v, M, v)


def _positive(name: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise InvalidInputError(f"{name} must be a positive integer, got {v!r}")
    return int(v)
