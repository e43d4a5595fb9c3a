"""robustgame.testing: each check passes a correct component and catches a broken one by name.

Each broken component below differs from a built-in in one way, and the test asserts that the
check fails with a message that names the component and that way.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

from robustgame.datasets.arima import ArimaDataset
from robustgame.registry import REGISTRY, spec
from robustgame.testing import (check_adversary, check_controller, check_dataset, check_forecaster, check_prior,
                                check_solver)

REPO = Path(__file__).resolve().parents[1]
# the built-ins that the broken components below derive from
MLPForecaster = spec("forecaster", "mlp").factory
MLPAdversary = spec("adversary", "mlp").factory
LQTrackingController = spec("controller", "lq_tracking").factory
Persistence = spec("prior", "persistence").factory


def _fails(match: str):
    return pytest.raises(AssertionError, match=match)


# -- forecasters ---------------------------------------------------------------------------
class MixesRows(MLPForecaster):
    def _forecast(self, history):
        out = super()._forecast(history)
        return out - out.mean(0, keepdim=True)  # a batch statistic


class NoNaNCheck(MLPForecaster):
    def _check_history(self, history):
        if history.ndim != 3 or tuple(history.shape[1:]) != (self.history_len, self.in_channels):
            super()._check_history(history)


class IgnoresHistory(MLPForecaster):
    def _forecast(self, history):
        return super()._forecast(torch.zeros_like(history))


class StatsNotSaved(MLPForecaster):
    def __init__(self, *args, history_mean=None, history_std=None, **kw):
        super().__init__(*args, **kw)
        self.mean = torch.as_tensor(0.0 if history_mean is None else history_mean)  # a plain attribute

    def _forecast(self, history):
        return super()._forecast(history - self.mean)


class UnseededInit(MLPForecaster):
    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        with torch.no_grad():  # a private generator seeded from the OS: not reproducible by torch.manual_seed
            self.net.layers[0].bias.copy_(torch.randn(self.net.layers[0].bias.shape, generator=torch.Generator()
                                                      .manual_seed(int.from_bytes(os.urandom(4), "little"))))


class InPlace(MLPForecaster):
    def predict(self, history):
        out = super().predict(history)
        history.mul_(1.0 + 1e-3)  # e.g. a normalisation done in place
        return out


@pytest.mark.parametrize("broken, match", [
    (UnseededInit, r"check_forecaster\(UnseededInit\) \[determinism and rows\]: two builds after the same"),
    # caught first by the keyword call, which sees the history changed by the call before it
    (InPlace, r"check_forecaster\(InPlace\) \[keys and shapes\]: the keyword call"),
    (MixesRows, r"check_forecaster\(MixesRows\) \[determinism and rows\]: a row's forecast must not depend"),
    (NoNaNCheck, r"check_forecaster\(NoNaNCheck\) \[bad input\]: a history with NaN: should raise InvalidInputError"),
    (IgnoresHistory, r"check_forecaster\(IgnoresHistory\) \[gradients\]: the forecast must depend"),
    (StatsNotSaved, r"check_forecaster\(StatsNotSaved\) \[state_dict\]"),
])
def test_check_forecaster_catches(broken, match) -> None:
    check_forecaster(MLPForecaster)  # the unbroken class passes
    with _fails(match):
        check_forecaster(broken)


# -- adversaries ---------------------------------------------------------------------------
class LeaksIntoMaskedChannels(MLPAdversary):
    def attack(self, history):
        return super().attack(history) + 1e-6 * self.layers_sum()

    def layers_sum(self):
        return sum(p.sum() for p in self.parameters())


class Unbounded(MLPAdversary):
    def perturbation(self, history):
        return 10.0 * super().perturbation(history)  # ten times past the box


@pytest.mark.parametrize("broken, match", [
    (LeaksIntoMaskedChannels, r"check_adversary\(LeaksIntoMaskedChannels\) \[channel mask\]: channel 1 is outside"),
    (Unbounded, r"check_adversary\(Unbounded\) \[bound\]: \|δ\| must stay within"),
])
def test_check_adversary_catches(broken, match) -> None:
    check_adversary(MLPAdversary)
    with _fails(match):
        check_adversary(broken)


# -- priors ----------------------------------------------------------------------------------
class LearnedPrior(Persistence):
    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.gain = torch.nn.Parameter(torch.ones(()))

    def _prior(self, history):
        return self.gain * super()._prior(history)


class DetachedPrior(Persistence):
    def _prior(self, history):
        return super()._prior(history).detach()


class ShortFramePrior(Persistence):
    def _frame(self, history):
        return history[:, -1:]  # one step, not H


@pytest.mark.parametrize("broken, match", [
    (LearnedPrior, r"check_prior\(LearnedPrior\) \[shapes\]: a prior must have no trainable parameters"),
    (ShortFramePrior, r"check_prior\(ShortFramePrior\) \[frame\]: frame must be \[N, H, p\]"),
    (DetachedPrior, r"check_prior\(DetachedPrior\) \[gradient and bad input\]: the prior must be differentiable"),
])
def test_check_prior_catches(broken, match) -> None:
    check_prior(Persistence)
    with _fails(match):
        check_prior(broken)


# -- controllers -----------------------------------------------------------------------------
class OffByOneStart(LQTrackingController):
    def _solve(self, x0, reference):
        x, u = super()._solve(x0, reference)
        return torch.cat([x[:, 1:2], x[:, 1:]], 1), u  # x[:, 0] is not x0


class IgnoresKeys(LQTrackingController):
    def forward(self, tensordict):
        x, u = self.solve(tensordict.get("x0"), tensordict.get("forecast"))
        tensordict.set(("plan", "x"), x)
        tensordict.set(("plan", "u"), u)
        return tensordict


@pytest.mark.parametrize("broken, match", [
    (OffByOneStart, r"check_controller\(OffByOneStart\) on problem 0 \(n = 1\) \[shapes, dynamics and bounds\]: "
                    r"x\[:, 0\] must be x0"),
    (IgnoresKeys, r"check_controller\(IgnoresKeys\) on problem 0 .*\[TensorDict form\]"),
])
def test_check_controller_catches(broken, match) -> None:
    check_controller(LQTrackingController)
    with _fails(match):
        check_controller(broken)


# -- solvers ---------------------------------------------------------------------------------
def _solver_class(name: str):
    return spec("solver", name).factory


def test_check_solver_catches_a_wrong_log_and_a_forgetful_state() -> None:
    Base = _solver_class("alternating_adam")
    check_solver(Base)

    class LogsAfter(Base):
        def step(self, closure):
            log = super().step(closure)
            return {**log, "game_cost": float(closure().item())}

    class Forgetful(Base):
        def load_state_dict(self, state_dict):
            pass

    with _fails(r"check_solver\(LogsAfter\) \[step log\]: game_cost .* is not 𝒥"):
        check_solver(LogsAfter)
    with _fails(r"check_solver\(Forgetful\) \[checkpoint\]: a solver restored from its state_dict"):
        check_solver(Forgetful)


# -- datasets --------------------------------------------------------------------------------
class SharesItsSplits(ArimaDataset):
    def split(self, name):
        super().split(name)
        return self._splits[name]  # not a copy


class Unseeded(ArimaDataset):
    calls = 0

    def _generate(self, split):
        Unseeded.calls += 1
        out = super()._generate(split)
        out["history"] = out["history"] + 1e-3 * Unseeded.calls
        return out


@pytest.mark.parametrize("broken, match", [
    (SharesItsSplits, r"check_dataset\(SharesItsSplits\) \[splits\]: split\(\) must return a copy"),
    (Unseeded, r"check_dataset\(Unseeded\) \[normaliser and determinism\]: the same arguments must give"),
])
def test_check_dataset_catches(broken, match) -> None:
    small = dict(n_train=8, n_test=4, n_ood=4, real_series=())
    check_dataset(ArimaDataset, **small)
    with _fails(match):
        check_dataset(broken, **small)


# -- the example plugin's tests use these checks ----------------------------------------------
def test_the_example_plugin_tests_pass() -> None:
    plugin = REPO / "plugins" / "robustgame-example"
    sys.path.insert(0, str(plugin))
    before = set(REGISTRY.available("forecaster"))
    try:
        path = plugin / "tests" / "test_gru.py"
        mod_spec = importlib.util.spec_from_file_location("robustgame_example_tests", path)
        module = importlib.util.module_from_spec(mod_spec)
        mod_spec.loader.exec_module(module)
        tests = [getattr(module, n) for n in dir(module) if n.startswith("test_")]
        assert tests and "check_forecaster" in path.read_text()
        for test in tests:
            test()
    finally:
        sys.path.remove(str(plugin))
        for name in set(REGISTRY.available("forecaster")) - before:
            REGISTRY.unregister("forecaster", name)
        sys.modules.pop("robustgame_example", None)
