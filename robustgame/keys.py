"""The key vocabulary: the TensorDict entries that components read and write.

Layout everywhere: batch first, time second, channels last, ``[N, T, channels]`` (as torch's
``batch_first`` RNN and Transformer layers expect). Every TensorDict that flows through the
library has ``batch_size=[N]``. The paper writes ``N x p x H``; convert only at the edges.

Shapes use: N batch, H history length, F forecast horizon, p history channels, q future
channels (the reference the controller tracks), n state size, m control size.

Per-sample costs are *sums* over time and channels (shape ``[N]``); scalars are their *mean*
over the batch. That one convention is used by every cost, loss and report.

=========================  ===============  ==================================================
key                        shape            meaning (written by)
=========================  ===============  ==================================================
``history``                [N, H, p]        observed past s_H (dataset)
``future``                 [N, F, q]        true future s_F (dataset)
``x0``                     [N, n]           controller's initial state (dataset)
``history_adv``            [N, H, p]        adversarially perturbed past s_H^adv (adversary)
``forecast``               [N, F, q]        forecast ŝ_F (forecaster)
``("plan", "x")``          [N, F+1, n]      planned states, ``x[:, 0] = x0`` (controller)
``("plan", "u")``          [N, F, m]        planned controls u_0..u_{F-1} (controller)
``("game", <term>)``       [N]              per-sample terms of the game cost (GameCost)
``loss_game``              []               the scalar game cost 𝒥, batch mean (GameCost): the
                                            only ``loss_*`` entry, at the top level, so code
                                            that sums the ``loss_*`` entries (torchrl's habit)
                                            gets 𝒥
``adv_mask``               [N] bool         optional: rows the adversary may perturb (the others
                                            stay clean, δ = 0 exactly); absent: every row
=========================  ===============  ==================================================

Components keep these as defaults and let a user rename them (``in_keys``/``out_keys``
arguments, or ``set_keys`` on the loss).
"""

from __future__ import annotations

HISTORY = "history"
FUTURE = "future"
X0 = "x0"
HISTORY_ADV = "history_adv"
FORECAST = "forecast"

PLAN = "plan"
PLAN_X = (PLAN, "x")
PLAN_U = (PLAN, "u")

GAME = "game"
#: J^C(û; x0, s_F): cost of the plan made on the forecast, scored on the truth.
COST_FORECAST_PLAN = (GAME, "control_forecast_plan")
#: J^C(u; x0, s_F): cost of the plan made on the truth (the best achievable).
COST_TRUE_PLAN = (GAME, "control_true_plan")
#: J^C(û) − J^C(u) ≥ 0: the regret of planning on the forecast.
REGRET = (GAME, "regret")
#: λf ‖s_F − ŝ_F‖²
FORECAST_PENALTY = (GAME, "forecast_penalty")
#: −λa ‖s_H − s_H^adv‖² (already signed as it enters 𝒥)
PERTURBATION_PENALTY = (GAME, "perturbation_penalty")
#: the per-sample game cost, the sum of the three terms above
GAME_COST = (GAME, "total")

#: the scalar 𝒥 at the top level (torchrl sums the entries named ``loss_*``; the per-sample
#: terms stay under ``"game"``, so that sum is 𝒥)
LOSS_GAME = "loss_game"
#: the former name of :data:`LOSS_GAME` (the same key; there is no nested ``("loss", "game")``)
LOSS_GAME_FLAT = LOSS_GAME
#: optional per-row flag ``[N]`` (bool): True where the adversary may perturb the history
ADV_MASK = "adv_mask"

__all__ = [
    "HISTORY",
    "FUTURE",
    "X0",
    "HISTORY_ADV",
    "FORECAST",
    "PLAN",
    "PLAN_X",
    "PLAN_U",
    "GAME",
    "COST_FORECAST_PLAN",
    "COST_TRUE_PLAN",
    "REGRET",
    "FORECAST_PENALTY",
    "PERTURBATION_PENALTY",
    "GAME_COST",
    "LOSS_GAME",
    "LOSS_GAME_FLAT",
    "ADV_MASK",
]
