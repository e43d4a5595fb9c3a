"""The runner's reported numbers, recomputed independently from a finished run's files.

One tiny ARIMA run (every scheme and every test condition the runner knows, seconds) is
reloaded from its directory: each scheme's saved forecaster and the final adversary (through
``_independent.load_run``), the dataset by its registered name. Every per-sample cost in
``results.json`` is then recomputed with cvxpy and a NumPy rollout (``_independent``), so a
wrong set of weights, a dropped term, an unattacked "attack" or a wrong interval shows up as
a wrong number, whatever shape the runner's code takes.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from robustgame.registry import REGISTRY
from robustgame.runner import run_experiment

from _independent import Recompute, perturb, tolerance


#: schemes and conditions the runner knows but the tiny configuration could not run, with why
LEFT_OUT: dict[str, str] = {}
#: settings applied where the runner has them: tiny sizes for the per-sample inner maximisation
#: and the attack, and a named extra test set (a noisier OoD draw)
OPTIONAL = ("pgd.iterations=4", "attack.steps=10", "attack.restarts=1",
            "evaluation.extra={noisier: {split: ood, dataset: {sigma_ood: 0.1, seed: 123}}}")


def _built_in(kind: str) -> list[str]:
    """The library's own registered schemes or conditions (not those a test or plugin added)."""
    return [n for n in REGISTRY.available(kind) if REGISTRY.spec(kind, n).source.startswith("robustgame.")]


def _everything(tiny):
    """The tiny configuration with every scheme and condition the runner knows that it accepts
    without further settings (so new ones, e.g. an ``attack`` condition, are held to the same
    numbers as soon as they exist; the others are listed in :data:`LEFT_OUT`)."""
    from robustgame.errors import ConfigError

    base = tiny()
    run = {"schemes.run": list(base.schemes.run), "evaluation.conditions": list(base.evaluation.conditions)}
    shrink = []
    for item in OPTIONAL:
        try:
            tiny(item)
            shrink.append(item)
        except ConfigError as exc:
            LEFT_OUT[item] = str(exc)

    def make():
        return tiny(*(f"{k}=[{', '.join(v)}]" for k, v in run.items()), "equilibrium.enabled=false", *shrink)

    for key, kind in (("schemes.run", "scheme"), ("evaluation.conditions", "condition")):
        for name in _built_in(kind):
            if name in run[key]:
                continue
            run[key].append(name)
            try:
                make()
            except ConfigError as exc:
                run[key].remove(name)
                LEFT_OUT[name] = str(exc)
    return make()


@pytest.fixture(scope="module")
def rc(tmp_path_factory, tiny) -> Recompute:
    out = tmp_path_factory.mktemp("numbers") / "run"
    run_experiment(_everything(tiny), out, progress=False)
    return Recompute(out)


@pytest.fixture(scope="module")
def recomputed(rc):
    """``{(weights_of, condition): terms}``: every scheme on every condition this module can
    rebuild, and every scheme's weights on the original test set (for the cross-check)."""
    adv = perturb(rc.run.adversary(), rc.split("adversarial")["history"])
    out = {}
    for scheme, conds in rc.results["schemes"].items():
        f = rc.run.forecaster(scheme)
        for cond in conds:
            if cond == "adversarial":
                out[scheme, cond] = rc.terms(cond, f, adv)
            elif cond not in (*ATTACKS, *CLOSED_LOOP) and rc.split(cond) is not None:
                out[scheme, cond] = rc.terms(cond, f)
    return out


#: the fresh attacks, each checked against the clean costs below (``process_attack`` moves the
#: series themselves, so there is no stored split to rescore; its generator is tested in
#: tests/test_process_threat.py)
ATTACKS = ("attack", "process_attack")
#: the closed-loop conditions: checked against robustgame.envs in test_load.py, and the attacked
#: ones against the clean episodes below
CLOSED_LOOP = ("closed_loop", "closed_loop_ood", "closed_loop_attack", "closed_loop_attack_ood")


def _reported(rc, scheme, cond) -> np.ndarray:
    return np.asarray(rc.results["schemes"][scheme][cond]["per_sample"], dtype=np.float64)


def test_every_reported_per_sample_cost_matches_an_independent_recomputation(rc, recomputed):
    schemes = rc.results["schemes"]
    conds = set(next(iter(schemes.values())))
    # the conditions this test must cover (others: the attacks below, the closed-loop episodes in
    # test_load.py against robustgame.envs, the attacked episodes below)
    assert {"original", "ood", "adversarial", "real"} <= conds
    assert {c for (_, c) in recomputed} >= conds - {*ATTACKS, *CLOSED_LOOP}, \
        "a condition was not recomputed"
    bad = []
    for (scheme, cond), terms in recomputed.items():
        rep = _reported(rc, scheme, cond)
        assert rep.shape == terms["cost"].shape, (scheme, cond)
        tol = tolerance(rep)
        # the comparison can see every term: each is far above the tolerance
        assert (terms["forecast_penalty"] > 100 * tol).any() and (terms["regret"] > 10 * tol).any()
        err = np.abs(rep - terms["cost"]) / tol
        if err.max() > 1:
            i = int(err.argmax())
            bad.append(f"{scheme}/{cond}: row {i}: reported {rep[i]:.6g}, recomputed {terms['cost'][i]:.6g} "
                       f"(|difference| = {err[i]:.3g} × the tolerance; means: reported {rep.mean():.6g}, "
                       f"recomputed {terms['cost'].mean():.6g}, of which the λf term {terms['forecast_penalty'].mean():.6g})")
    assert not bad, "\n".join(bad)


def test_the_regret_is_nonnegative_and_the_means_are_the_per_sample_means(rc, recomputed):
    for (scheme, cond), terms in recomputed.items():
        assert (terms["regret"] > -1e-6).all(), (scheme, cond)  # cvxpy's plan on the truth is optimal
        entry = rc.results["schemes"][scheme][cond]
        assert entry["mean"] == pytest.approx(float(np.mean(entry["per_sample"])), rel=1e-12, abs=1e-12)


def test_each_scheme_is_scored_with_its_own_weights(rc):
    """Each scheme's reported costs match its own saved forecaster and no other scheme's."""
    schemes = list(rc.results["schemes"])
    f = {s: rc.run.forecaster(s) for s in schemes}
    for cond in ("original", "ood"):
        with_weights = {s: rc.terms(cond, f[s])["cost"] for s in schemes}
        for s in schemes:
            rep = _reported(rc, s, cond)
            tol = tolerance(rep)
            for t in schemes:
                err = (np.abs(rep - with_weights[t]) / tol).max()  # in units of the tolerance
                if t == s:
                    assert err <= 1, f"{s} on {cond} does not match its own weights ({err:.3g} × the tolerance)"
                else:
                    assert err > 10, (f"{s} on {cond} matches {t}'s weights (max difference {err:.3g} × the "
                                      f"tolerance): is {s} evaluated with {t}'s forecaster?")


def test_the_schemes_per_sample_costs_differ(rc):
    schemes = rc.results["schemes"]
    for cond in next(iter(schemes.values())):
        for i, s in enumerate(schemes):
            for t in list(schemes)[i + 1:]:
                a, b = _reported(rc, s, cond), _reported(rc, t, cond)
                assert (np.abs(a - b) > 10 * tolerance(a)).any(), f"{s} and {t} report the same costs on {cond}"


def test_synthetic_adversarial_histories_are_attacked_within_the_bound(rc):
    cfg = rc.config
    clean = rc.split("adversarial")["history"]
    attacked = perturb(rc.run.adversary(), clean)
    d = (attacked - clean).double().numpy()  # [N, H, p]
    assert (np.abs(d).reshape(len(d), -1).max(axis=1) > 0).all(), "some test histories are not perturbed"
    chans = rc.ds.info.adversary_channels
    others = [c for c in range(d.shape[-1]) if chans is not None and c not in chans]
    assert (d[..., others] == 0).all()
    bound = cfg["adversary"].get("bound")
    if bound is not None:  # |δ| < b · σ_H on each attacked channel (a scaled tanh)
        limit = np.asarray(bound, dtype=np.float64) * rc.sigma_h[chans if chans is not None else slice(None)]
        assert (np.abs(d[..., chans if chans is not None else slice(None)]) <= limit * (1 + 1e-6)).all()
    # the reported condition is not the clean one, and it costs the Original scheme strictly more
    for scheme in rc.results["schemes"]:
        a, o = _reported(rc, scheme, "adversarial"), _reported(rc, scheme, "original")
        assert (np.abs(a - o) > 10 * tolerance(o)).any(), f"{scheme}'s Synthetic Adversarial costs equal its clean ones"
    a, o = _reported(rc, "original", "adversarial"), _reported(rc, "original", "original")
    assert a.mean() > o.mean() + 10 * tolerance(o).mean(), (a.mean(), o.mean())


def test_the_attack_condition_is_an_attack(rc):
    """``attack``: a fresh attack on each scheme's frozen forecaster, on the original test set."""
    schemes = rc.results["schemes"]
    if "attack" not in next(iter(schemes.values())):
        pytest.skip("the runner has no 'attack' condition yet (robustgame.conditions)")
    for scheme in schemes:
        att, clean = _reported(rc, scheme, "attack"), _reported(rc, scheme, "original")
        assert (att >= clean - tolerance(clean)).all(), f"the attack lowered {scheme}'s cost on some rows"
        assert att.mean() > clean.mean() + 10 * tolerance(clean).mean(), f"the attack did not raise {scheme}'s cost"
    histories = getattr(rc.run, "histories", None)
    if histories is None:
        pytest.skip("the run loader does not expose the attack's histories (Run.histories(condition, scheme)); "
                    "only the cost bounds were checked")
    clean = rc.split("attack")["history"]
    chans = rc.ds.info.adversary_channels
    bound = rc.config["adversary"].get("bound")
    for scheme in schemes:
        h = histories("attack", scheme)
        d = (h - clean).double().numpy()
        others = [c for c in range(d.shape[-1]) if chans is not None and c not in chans]
        assert (d[..., others] == 0).all() and np.abs(d).max() > 0
        if bound is not None:
            sel = chans if chans is not None else slice(None)
            assert (np.abs(d[..., sel]) <= np.asarray(bound) * rc.sigma_h[sel] * (1 + 1e-6)).all()
        terms = rc.terms("attack", rc.run.forecaster(scheme), h)
        rep = _reported(rc, scheme, "attack")
        assert (np.abs(rep - terms["cost"]) <= tolerance(rep)).all(), scheme


def test_the_process_attack_never_lowers_a_cost_and_raises_every_schemes(rc):
    """``process_attack`` keeps the unperturbed innovations among its candidates, so no row may
    cost less than on the clean test set, and a real attack raises every scheme's mean."""
    schemes = rc.results["schemes"]
    if "process_attack" not in next(iter(schemes.values())):
        pytest.skip("the tiny run could not run process_attack: " + LEFT_OUT.get("process_attack", "?"))
    for scheme in schemes:
        att, clean = _reported(rc, scheme, "process_attack"), _reported(rc, scheme, "original")
        assert (att >= clean - tolerance(clean)).all(), f"the process attack lowered {scheme}'s cost on some rows"
        assert att.mean() > clean.mean() + 10 * tolerance(clean).mean(), \
            f"the process attack did not raise {scheme}'s cost"


def test_the_closed_loop_attack_never_lowers_an_episodes_cost(rc):
    """``closed_loop_attack(_ood)``: the same episodes as ``closed_loop(_ood)`` (the same floor), with
    δ = 0 among the attack's candidates, so no episode costs less than clean and the mean rises."""
    schemes = rc.results["schemes"]
    for attacked, clean in (("closed_loop_attack", "closed_loop"), ("closed_loop_attack_ood", "closed_loop_ood")):
        if attacked not in next(iter(schemes.values())):
            pytest.skip(f"the tiny run has no {attacked!r}")
        for scheme in schemes:
            a, c = _reported(rc, scheme, attacked), _reported(rc, scheme, clean)
            assert a.shape == c.shape
            assert (a >= c - 1e-6 * (1 + np.abs(c))).all(), (scheme, attacked)
            assert a.mean() > c.mean(), (scheme, attacked)


def test_every_scheme_and_condition_of_the_runner_is_covered(rc):
    if LEFT_OUT:
        pytest.skip("not covered by the tiny run (its configuration refused them): "
                    + "; ".join(f"{k}: {v}" for k, v in LEFT_OUT.items()))


def test_every_ci95_is_scipys_t_interval(rc):
    assert rc.config["evaluation"]["ci"] == "t"
    for scheme, conds in rc.results["schemes"].items():
        for cond, entry in conds.items():
            x = np.asarray(entry["per_sample"])
            lo, hi = scipy.stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=scipy.stats.sem(x))
            assert entry["ci95"] == pytest.approx([lo, hi], rel=1e-12, abs=1e-12), (scheme, cond)
