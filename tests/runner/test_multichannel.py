"""The runner on a dataset with several channels, of which the adversary may touch only some.

Every other runner test uses ARIMA (one channel), where a dropped channel mask changes nothing.
Here a small synthetic dataset (ego channel 0, two "other car" channels 1 and 2, which alone
the adversary may perturb) is registered for the module and run end to end at a tiny size.
"""

from __future__ import annotations


import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

import robustgame as rg
from robustgame.datasets.base import DatasetInfo, ForecastDataset, split_seed
from robustgame.registry import REGISTRY
from robustgame.runner import run_experiment

from _independent import Recompute, perturb, tolerance

NAME = "_test_multichannel"
ATTACKED = [1, 2]


class MultiChannel(ForecastDataset):
    """Ego series (channel 0, which the future continues) and two noisy views of its level."""

    name = NAME
    split_names = ("train", "test", "ood", "extra")

    def __init__(self, seed: int = 0, dtype="float32", cache_dir=None, cache: bool = True, *, n_train: int = 48,
                 n_test: int = 24, n_ood: int = 24, n_extra: int = 48, history_len: int = 10, horizon: int = 10):
        super().__init__(seed=seed, dtype=dtype, cache_dir=cache_dir, cache=cache)
        self.sizes = {"train": n_train, "test": n_test, "ood": n_ood, "extra": n_extra}
        self.H, self.F = history_len, horizon

    @property
    def info(self) -> DatasetInfo:
        return DatasetInfo(history_len=self.H, in_channels=3, horizon=self.F, out_channels=1, state_dim=1,
                           adversary_channels=list(ATTACKED), channel_names=["ego", "other_a", "other_b"], dt=None,
                           future_channel_names=["ego"], ego_channels=[0])

    def _generate(self, split: str) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(split_seed(self.seed, NAME, split))
        n, T = self.sizes[split], self.H + self.F
        sigma = 0.05 if split == "ood" else 0.01
        level = rng.uniform(1.0, 5.0, size=(n, 1))
        t = np.arange(T)[None, :]
        ego = level + (1.0 - level) * 0.8 ** t + sigma * rng.standard_normal((n, T)).cumsum(axis=1)
        other_a = level + 0.1 * rng.standard_normal((n, self.H))
        other_b = 2.0 - 0.5 * level + 0.1 * rng.standard_normal((n, self.H))
        history = np.stack([ego[:, : self.H], other_a, other_b], axis=-1)
        return {"history": history, "future": ego[:, self.H:, None], "x0": np.ones((n, 1))}


@pytest.fixture(scope="module")
def rc(tmp_path_factory, tiny) -> Recompute:
    rg.register("dataset", NAME)(MultiChannel)
    try:
        cfg = tiny(f"dataset={{name: {NAME}, n_train: 48, n_test: 24, n_ood: 24, n_extra: 48}}",
                   "schemes.run=[original, random, robust]", "random.noise_channels=adversary",
                   "evaluation.conditions=[original, ood, adversarial]", "equilibrium.enabled=false",
                   "game.iterations=6", "evaluation.extra={}")
        out = tmp_path_factory.mktemp("multichannel") / "run"
        run_experiment(cfg, out, progress=False)
        yield Recompute(out)
    finally:
        REGISTRY.unregister("dataset", NAME)


def test_the_adversary_changes_only_the_datasets_adversary_channels(rc):
    adversary = rc.run.adversary()
    clean = rc.split("adversarial")["history"]
    attacked = perturb(adversary, clean)
    kept = [c for c in range(clean.shape[-1]) if c not in ATTACKED]
    # the channels it may not touch pass through bit for bit, the others move on every row
    changed = (attacked[..., kept] != clean[..., kept]).flatten(0, 1).any(dim=0).tolist()
    assert not any(changed), f"the adversary changed channel(s) {[c for c, x in zip(kept, changed) if x]}, " \
                             f"outside the dataset's adversary_channels {ATTACKED}"
    moved = (attacked[..., ATTACKED] - clean[..., ATTACKED]).abs().flatten(1).amax(dim=1)
    assert (moved > 0).all()
    mask = getattr(adversary, "channel_mask", ATTACKED)
    assert mask == ATTACKED, f"the built adversary's channel_mask is {mask}, the dataset's adversary_channels {ATTACKED}"
    bound = rc.config["adversary"].get("bound")
    if bound is not None:
        d = (attacked - clean)[..., ATTACKED].double().numpy()
        assert (np.abs(d) <= float(bound) * rc.sigma_h[ATTACKED] * (1 + 1e-6)).all()


def test_the_multichannel_costs_match_an_independent_recomputation(rc):
    attacked = perturb(rc.run.adversary(), rc.split("adversarial")["history"])
    for scheme, conds in rc.results["schemes"].items():
        f = rc.run.forecaster(scheme)
        for cond in conds:
            terms = rc.terms(cond, f, attacked if cond == "adversarial" else None)
            rep = np.asarray(conds[cond]["per_sample"])
            assert (np.abs(rep - terms["cost"]) <= tolerance(rep)).all(), (scheme, cond)
    a = np.asarray(rc.results["schemes"]["original"]["adversarial"]["per_sample"])
    o = np.asarray(rc.results["schemes"]["original"]["original"]["per_sample"])
    assert (np.abs(a - o) > 10 * tolerance(o)).any()


# -- the row mask: the robust schemes perturb only the added rows (GameCost's adv_mask) --------
class _AddOne(TensorDictModuleBase):
    """history_adv = history + 1 on every row and channel."""

    in_keys = ["history"]
    out_keys = ["history_adv"]

    def forward(self, td):
        td.set("history_adv", td.get("history") + 1.0)
        return td


def _game(adversary, H=4, p=3):
    forecaster = rg.make("forecaster", "mlp", history_len=H, in_channels=p, horizon=H, out_channels=1, hidden_size=8)
    controller = rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=H)
    return rg.GameCost(forecaster, adversary, controller, lambda_f=1.0, lambda_a=1.0)


def test_the_game_perturbs_only_the_flagged_rows():
    history = torch.randn(5, 4, 3)
    history[0, 0, 0] = -0.0  # a copy, not x + 0, keeps the sign of zero
    flags = torch.tensor([False, True, False, True, True])
    batch = {"history": history.clone(), "future": torch.randn(5, 4, 1), "x0": torch.ones(5, 1)}
    out = _game(_AddOne())(TensorDict({**batch, "adv_mask": flags}, batch_size=[5]))
    h = out.get("history_adv")
    assert torch.equal(h[flags], history[flags] + 1.0), "a flagged row was not perturbed"
    assert torch.equal(h[~flags], history[~flags]), "a row without the adv_mask flag was perturbed"
    assert torch.signbit(h[0, 0, 0])
    pen = out.get(("game", "perturbation_penalty"))
    assert (pen[~flags] == 0).all() and (pen[flags] < 0).all()
    # without flags, every row is perturbed
    out = _game(_AddOne())(TensorDict(batch, batch_size=[5]))
    assert torch.equal(out.get("history_adv"), history + 1.0)
    # and with a registered adversary: the flagged rows get exactly what the adversary gives them
    torch.manual_seed(0)
    adv = rg.make("adversary", "mlp", history_len=4, in_channels=3, channel_mask=[2], hidden_size=8)
    with torch.no_grad():
        for prm in adv.parameters():
            prm.add_(0.1 * torch.randn_like(prm))
    got = _game(adv)(TensorDict({**batch, "adv_mask": flags}, batch_size=[5])).get("history_adv")
    want = perturb(adv, history)
    assert not torch.equal(want, history)
    assert torch.equal(got[flags], want[flags]) and torch.equal(got[~flags], history[~flags])
