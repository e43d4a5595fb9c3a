"""The closed-loop policy: (adversary →) forecaster → controller → first control.

:func:`mpc_policy` chains the library's TensorDict modules into one
:class:`~tensordict.nn.TensorDictSequential` that reads an environment's observation and writes
its ``"action"``, so ``env.rollout(K, policy)`` runs the receding-horizon loop: at every step
the (perturbed) history is forecast, the MPC plans on the forecast from the current state,
and only the first control is applied.

Each component keeps its own keys: :class:`Wired` feeds it a TensorDict holding just its
``in_keys`` (filled from the chain's keys) and copies its ``out_keys`` back, so a forecaster
reading ``"history"`` can be fed the adversary's ``"history_adv"`` without renaming anything.
"""

from __future__ import annotations

from typing import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame import keys
from robustgame.costs import GameCost
from robustgame.errors import InvalidInputError

__all__ = ["mpc_policy", "Wired", "TrueFuture", "FirstControl"]


def _module_placement(module) -> tuple[torch.dtype | None, torch.device | None]:
    """The dtype and device of a module's first floating parameter or buffer (``None``: it has none)."""
    if isinstance(module, torch.nn.Module):
        for t in list(module.parameters()) + list(module.buffers()):
            if t.is_floating_point():
                return t.dtype, t.device
    return None, None


def _check_td_module(module) -> None:
    if not (hasattr(module, "in_keys") and hasattr(module, "out_keys")):
        raise InvalidInputError(f"{type(module).__name__} is not a TensorDict module (it has no in_keys/out_keys); "
                                f"wrap it in tensordict.nn.TensorDictModule(fn, in_keys=..., out_keys=...)")


class Wired(TensorDictModuleBase):
    """Run a TensorDict module on chain keys of our choosing.

    Args:
        module: a TensorDict module with ``in_keys`` and ``out_keys``.
        inputs: module in-key -> chain key to read it from (keys not named are read as is).
        outputs: module out-key -> chain key to write it to; when given, only the keys it names
            are written (default: every out-key, as is).

    Inputs are moved to the module's dtype and device (a float32 forecaster on a GPU in a
    float64 CPU environment) and its outputs back to the chain's: the first input's dtype, the
    TensorDict's device.
    """

    def __init__(self, module, inputs: Mapping[NestedKey, NestedKey] | None = None,
                 outputs: Mapping[NestedKey, NestedKey] | None = None) -> None:
        super().__init__()
        _check_td_module(module)
        self.module = module
        inputs, outputs = dict(inputs or {}), dict(outputs or {})
        self._mod_in, self._mod_out = list(module.in_keys), list(module.out_keys)
        self.in_keys = [inputs.get(k, k) for k in self._mod_in]
        if outputs:
            missing = [k for k in outputs if k not in self._mod_out]
            if missing:
                raise InvalidInputError(f"{type(module).__name__} writes {self._mod_out}, not {missing}")
            self._mod_out = list(outputs)
        self.out_keys = [outputs.get(k, k) for k in self._mod_out]
        self._dtype, self._device = _module_placement(module)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = [tensordict.get(k) for k in self.in_keys]
        out_dtype = values[0].dtype if values and values[0].is_floating_point() else None
        out_device = values[0].device if values else None
        values = [v.to(device=self._device, dtype=self._dtype if v.is_floating_point() else None) for v in values]
        sub = TensorDict(dict(zip(self._mod_in, values)), batch_size=tensordict.batch_size, device=self._device)
        res = self.module(sub)
        for mk, k in zip(self._mod_out, self.out_keys):
            v = res.get(mk)
            tensordict.set(k, v.to(device=out_device, dtype=out_dtype if v.is_floating_point() else None))
        return tensordict


class TrueFuture(TensorDictModuleBase):
    """The perfect forecaster: ``forecast = future`` (the truth the environment exposes)."""

    def __init__(self, in_key: NestedKey = keys.FUTURE, out_key: NestedKey = keys.FORECAST) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], tensordict.get(self.in_keys[0]).clone())
        return tensordict


class FirstControl(torch.nn.Module):
    """``u [N, F, m] -> u[:, 0] [N, m]``: receding horizon applies the plan's first control."""

    def forward(self, u: Tensor) -> Tensor:
        return u[:, 0]


def mpc_policy(forecaster, controller, adversary=None, *, history_key: NestedKey = keys.HISTORY,
               state_key: NestedKey = keys.X0, action_key: NestedKey = "action") -> TensorDictSequential:
    """(adversary →) forecaster → controller → first control, as a ``TensorDictSequential``.

    Args:
        forecaster: reads a history ``[N, H, p]``, writes a forecast ``[N, F, q]`` (any TensorDict
            module; :class:`TrueFuture` for the perfect one).
        controller: a controller (reads ``[x0, reference]``, writes ``[states, controls]``).
        adversary: optional; reads the observed history and writes a perturbed one (its first
            in- and out-keys), which the forecaster then reads: the attack acts at every step.
            Further in-keys are read from the observation as named. A per-sample attack
            (``pgd``) needs the cost it maximises: pass a
            :class:`~robustgame.costs.GameCost` holding it (it reads ``history``, ``future``,
            ``x0`` and writes ``history_adv``), so each step's attack maximises that step's 𝒥.
        history_key, state_key, action_key: the environment's keys.

    The chain writes ``"history_adv"`` (with an adversary), ``"forecast"``, ``("plan", "x")``
    ``[N, F+1, n]``, ``("plan", "u")`` ``[N, F, m]`` and the action ``[N, m]``.
    """
    parts: list[TensorDictModuleBase] = []
    seen = history_key
    if adversary is not None:
        if getattr(adversary, "per_sample", False) is True and not isinstance(adversary, GameCost):
            raise InvalidInputError(
                f"{type(adversary).__name__} maximises the game cost per sample, so it needs that cost: pass "
                f"GameCost(forecaster, adversary, controller, lambda_f, lambda_a, ...) as the adversary")
        if not hasattr(adversary, "in_keys"):
            adversary = TensorDictModule(adversary, in_keys=[keys.HISTORY], out_keys=[keys.HISTORY_ADV])
        parts.append(Wired(adversary, {adversary.in_keys[0]: history_key}, {adversary.out_keys[0]: keys.HISTORY_ADV}))
        seen = keys.HISTORY_ADV
    for m in (forecaster, controller):
        _check_td_module(m)
    if isinstance(forecaster, TrueFuture):
        parts.append(forecaster)
    else:
        parts.append(Wired(forecaster, {forecaster.in_keys[0]: seen}, {forecaster.out_keys[0]: keys.FORECAST}))
    c_in, c_out = controller.in_keys, controller.out_keys
    parts.append(Wired(controller, {c_in[0]: state_key, c_in[1]: keys.FORECAST},
                       {c_out[0]: keys.PLAN_X, c_out[1]: keys.PLAN_U}))
    parts.append(TensorDictModule(FirstControl(), in_keys=[keys.PLAN_U], out_keys=[action_key]))
    return TensorDictSequential(*parts)
