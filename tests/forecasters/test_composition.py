"""Composing an adversary and a forecaster by hand cannot silently drop the adversary."""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

import robustgame as rg
from robustgame import keys
from robustgame.errors import CompositionWarning


def _parts(in_keys=None):
    torch.manual_seed(0)
    adversary = rg.make("adversary", "mlp", history_len=5, in_channels=1, bound=0.5)
    with torch.no_grad():  # the last layer starts at zero (δ = 0); give the adversary something to do
        for p in adversary.parameters():
            p.add_(0.3 * torch.randn_like(p))
    forecaster = rg.make("forecaster", "mlp", history_len=5, in_channels=1, horizon=4, out_channels=1,
                         in_keys=in_keys)
    controller = rg.make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4)
    td = TensorDict({keys.HISTORY: torch.randn(8, 5, 1), keys.FUTURE: torch.randn(8, 4, 1),
                     keys.X0: torch.randn(8, 1)}, batch_size=[8])
    return adversary, forecaster, controller, td


def test_a_chain_whose_forecaster_reads_the_clean_history_warns_naming_the_keys_and_the_fix() -> None:
    adversary, forecaster, controller, td = _parts()
    chain = TensorDictSequential(adversary, forecaster, controller)
    with pytest.warns(CompositionWarning, match=r"reads 'history'.*'history_adv'.*in_keys=\['history_adv'\]"):
        out = chain(td.clone())
    # what the warning is about: the forecast is the clean one
    torch.testing.assert_close(out[keys.FORECAST], forecaster(td.clone())[keys.FORECAST], rtol=0, atol=0)
    with warnings.catch_warnings():  # and it can be made an error
        warnings.simplefilter("error", CompositionWarning)
        with pytest.raises(CompositionWarning):
            chain(td.clone())


def test_the_fixed_chain_forecasts_from_the_perturbed_history_and_agrees_with_game_cost() -> None:
    adversary, forecaster, controller, td = _parts(in_keys=[keys.HISTORY_ADV])
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompositionWarning)
        out = TensorDictSequential(adversary, forecaster, controller)(td.clone())
        clean = forecaster(td.clone().set(keys.HISTORY_ADV, td[keys.HISTORY]))[keys.FORECAST]
        game = rg.GameCost(forecaster, adversary, controller, lambda_f=1.0, lambda_a=1.0)(td.clone())
    assert not torch.allclose(out[keys.FORECAST], clean)  # the adversary changed the forecast
    torch.testing.assert_close(game[keys.FORECAST], out[keys.FORECAST])
    assert (out[keys.PLAN_U] != 0).any()


def test_game_cost_and_a_prepared_adversarial_set_do_not_warn() -> None:
    adversary, forecaster, controller, td = _parts()
    prepared = adversary(td.clone())  # holds history and history_adv, as a precomputed test set does
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompositionWarning)
        rg.GameCost(forecaster, adversary, controller, 1.0, 1.0)(prepared.clone())
        rg.GameCost(forecaster, "precomputed", controller, 1.0, 1.0)(prepared.clone())
        forecaster(td.clone())  # no history_adv at all
