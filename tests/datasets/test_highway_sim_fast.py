"""The fast lane-swap simulation (_FastCar) is highway-env's simulation, bit for bit.

Each check runs the same thing twice: through ``SwapDriver`` (highway-env's own, unmodified
methods: the reference) and through ``_FastCar`` (the re-implemented, fused methods), and
requires identical floats (the same bits, no tolerance). Whole trials cover both regimes and
behaviours (crashes included); the method-level checks put the cars in random states that
trials seldom reach (saturated commands, far off-lane, lane ties, bumpers touching).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("highway_env")

from highway_env.road.lane import StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402

from robustgame.datasets import _highway_sim as sim  # noqa: E402

COMBOS = [(r, b) for r in ("in", "ood") for b in sim.BEHAVIOURS]


def _bits(x):
    """Floats (numpy's too) as their exact bits, recursively: -0.0 != 0.0, NaN == NaN."""
    if isinstance(x, (float, np.floating)):
        return float(x).hex()
    if isinstance(x, (tuple, list)):
        return type(x)(_bits(v) for v in x)
    return x


def _same(a: dict, b: dict) -> bool:
    """Identical results; states compared as bytes (stricter than np.array_equal: the sign of zero)."""
    sa, sb = a["states"], b["states"]
    return sa.shape == sb.shape and sa.dtype == sb.dtype and sa.tobytes() == sb.tobytes() \
        and a["crashed"] == b["crashed"] and a["ego_yields"] == b["ego_yields"]


def _check_trials(seeds, regime: str, behaviour: str, **kw) -> list[dict]:
    out = []
    for seed in seeds:
        ref = sim.simulate_trial(seed, sim.REGIMES[regime], behaviour, reference=True, **kw)
        fast = sim.simulate_trial(seed, sim.REGIMES[regime], behaviour, **kw)
        assert fast["states"].shape == ref["states"].shape and fast["states"].dtype == np.float64
        if not _same(ref, fast):
            k = np.argwhere(ref["states"] != fast["states"])
            pytest.fail(f"{regime}/{behaviour} seed {seed} {kw}: first differing [car, step, channel] "
                        f"{k[:1].tolist()}, crashed {ref['crashed']} vs {fast['crashed']}")
        out.append(ref)
    return out


@pytest.mark.parametrize("regime,behaviour", COMBOS)
def test_trials_identical(regime, behaviour):
    # 30 trials per regime x behaviour (~2-3 s); seeds 3, 45 (in) and 34 (ood) crash under "stock",
    # so the impact/crash path is compared too; large seeds like the dataset's. More with --runslow.
    results = _check_trials(list(range(26)) + [34, 45, 2**32 - 1, 1234567891], regime, behaviour)
    if behaviour == "stock":
        assert any(r["crashed"] for r in results)
    assert len({r["ego_yields"] for r in results}) == 2


@pytest.mark.parametrize("kw", [dict(minjerk=True), dict(minjerk=False), dict(lead_in=0.0), dict(sim_hz=10),
                                dict(sim_hz=40, record_dt=0.05, n_record=120), dict(n_record=0)])
def test_trial_options_identical(kw):
    for regime, behaviour in COMBOS:
        _check_trials([5], regime, behaviour, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("regime,behaviour", COMBOS)
def test_many_trials_identical(regime, behaviour):
    _check_trials(range(26, 326), regime, behaviour)


# -- method level -------------------------------------------------------------------------------
def _pair(seed: int, behaviour: str):
    """The same trial set up twice: (reference cars, cars for the fast path)."""
    ref, _ = sim._setup(seed, sim.REGIMES["in"], behaviour, None, 2.0)
    fast, _ = sim._setup(seed, sim.REGIMES["in"], behaviour, None, 2.0)
    return ref.vehicles, fast.vehicles


def _fast_cars(cars):
    lanes = sim._axis_lanes(cars[0].road)
    return [sim._FastCar(c, lanes) for c in cars]


def _random_state(rng, near: bool):
    x = rng.uniform(20, 300)
    y = rng.choice([rng.uniform(-3, 7), 2.0, 0.0, 4.0, 6.0, -2.0])  # 2.0: equidistant lanes
    dx = rng.uniform(-7, 7) if near else rng.uniform(-60, 60)
    dy = rng.choice([rng.uniform(-4.5, 4.5), 0.0, 4.0, -4.0, 2.0])
    return [dict(x=x, y=y, h=rng.choice([rng.normal(0, 0.15), rng.uniform(-1.2, 1.2), 0.0]),
                 v=rng.choice([rng.uniform(15, 50), rng.uniform(-0.02, 0.02), 0.0]),
                 steer=rng.uniform(-1.1, 1.1), acc=rng.uniform(-6, 6), ts=rng.uniform(20, 48),
                 tgt=int(rng.integers(2)), timer=rng.uniform(0, 1), clock=rng.uniform(0, 6)),
            dict(x=x + dx, y=y + dy, h=rng.normal(0, 0.15), v=rng.uniform(15, 50), steer=rng.uniform(-0.3, 0.3),
                 acc=rng.uniform(-6, 6), ts=rng.uniform(20, 48), tgt=int(rng.integers(2)),
                 timer=rng.uniform(0, 1), clock=rng.uniform(0, 6))]


def _put(cars, states) -> None:
    """Put each (reference) car in a state; the lane comes from highway-env's on_state_update."""
    for car, st in zip(cars, states):
        car.position[:] = (st["x"], st["y"])
        car.heading, car.speed, car.target_speed = float(st["h"]), float(st["v"]), float(st["ts"])
        car.action = {"steering": float(st["steer"]), "acceleration": float(st["acc"])}
        car.timer, car._clock = float(st["timer"]), float(st["clock"])
        car.crashed, car.impact = False, None
    for car, st in zip(cars, states):
        car.on_state_update()
        car.target_lane_index = ("0", "1", st["tgt"])


def _snapshot(cars):
    return [(c.position.tolist(), c.heading, c.speed, c.lane_index[2], c.target_lane_index[2], c.timer, c._clock,
             c.action["steering"], c.action["acceleration"], c.target_speed, c.enable_lane_change, c.crashed,
             c._ref_lane[2], c._ref_start, c._ref_offset) for c in cars]


def _fast_snapshot(cars):
    return [([c.x, c.y], c.heading, c.speed, c.lane, c.target, c.timer, c.clock, c.steering, c.acc,
             c.target_speed, c.enable_lane_change, c.crashed, c.ref_lane, c.ref_start, c.ref_offset) for c in cars]


def test_methods_identical_on_random_states():
    rng = np.random.default_rng(0)
    n_lane_tie = n_changes = 0
    for trial in range(300):
        behaviour = sim.BEHAVIOURS[trial % 2]
        ref, fast = _pair(trial, behaviour)
        states = _random_state(rng, near=trial % 3 == 0)
        for cars in (ref, fast):
            _put(cars, states)
            for c in cars:  # a manoeuvre under way, with and without the min-jerk reference
                c._ref_lane, c._ref_start, c._ref_offset = ("0", "1", 1), 0.5, 1.5
                c.minjerk = bool(trial % 4 < 2)
        r0, r1 = ref
        f0, f1 = fast_cars = _fast_cars(fast)
        for st in states:  # on_state_update's lane
            want = r0.road.network.get_closest_lane_index(np.array([st["x"], st["y"]]), st["h"])
            assert f0.closest_lane(st["x"], st["y"], st["h"]) == want[2]
        n_lane_tie += states[0]["y"] == 2.0 and states[0]["h"] == 0.0
        for lane in (0, 1):
            got = f0.front_rear(f1, lane)
            want = r0.road.neighbour_vehicles(r0, ("0", "1", lane))
            assert [v is not None for v in got] == [v is not None for v in want]
            assert all(w is None or w is r1 for w in want)
        for ego, front in ((0, 1), (1, 0), (0, None)):
            args_r = (ref[ego], ref[front] if front is not None else None)
            args_f = (fast_cars[ego], fast_cars[front] if front is not None else None)
            assert _bits(f0.accel(*args_f)) == _bits(r0.acceleration(*args_r))
            if front is not None:
                assert _bits(f1.gap(*args_f)) == _bits(r1.desired_gap(*args_r))
        # a whole act + step of the road (negotiation, MOBIL, steering, IDM, kinematics, collisions)
        ref[0].road.act()
        ref[0].road.step(0.05)
        f0.act(f1)
        f1.act(f0)
        f0.step(0.05)
        f1.step(0.05)
        f0.collide(f1, 0.05)
        n_changes += any(c.target_lane_index != c.lane_index for c in ref)
        assert _bits(_fast_snapshot(fast_cars)) == _bits(_snapshot(ref))
        assert [f.state() for f in fast_cars] == [sim._state(c) for c in ref]
    assert n_lane_tie > 0 and n_changes > 30


def test_collision_checks_identical():
    """_FastCar.collide (Python pre-checks, highway-env's code as the fall-back) against handle_collisions."""
    rng = np.random.default_rng(1)
    decided_fast = contacts = 0
    for _ in range(1500):
        ref, fast = _pair(0, "negotiate")
        x, y = rng.uniform(20, 1500), rng.uniform(-2, 6)
        st = [dict(x=x, y=y, h=rng.normal(0, 0.3)), dict(x=x + rng.uniform(-8, 8), y=y + rng.uniform(-4.5, 4.5),
                                                          h=rng.normal(0, 0.3))]
        speeds = rng.uniform(0, 50, size=2)
        for cars in (ref, fast):
            for c, s, v in zip(cars, st, speeds):
                c.position[:] = (s["x"], s["y"])
                c.heading, c.speed = float(s["h"]), float(v)
        f0, f1 = _fast_cars(fast)
        ref[0].handle_collisions(ref[1], 0.05)
        separated = f0._separated(f1, 0.05)
        f0.collide(f1, 0.05)
        assert [f0.crashed, f1.crashed] == [ref[0].crashed, ref[1].crashed]
        assert [f0.impact, f1.impact] == [None if c.impact is None else tuple(c.impact.tolist()) for c in ref]
        contacts += ref[0].impact is not None
        if separated:  # the Python check's "no contact" must be highway-env's
            assert ref[0].impact is None and not ref[0].crashed
            decided_fast += 1
    assert contacts > 20 and decided_fast > 200  # both outcomes, and the Python check does decide


def test_trial_leaving_the_road_runs_on_the_reference_path():
    # 60 s at 37-44 m/s passes the end of the 2 km road, where highway-env's follow_road acts
    kw = dict(n_record=60, record_dt=1.0)
    road, _ = sim._setup(0, sim.REGIMES["ood"], "negotiate", None, 2.0)
    with pytest.raises(sim._LeftRoad):
        sim._simulate_fast(road, 60, 20, 0.05)
    _check_trials([0], "ood", "negotiate", **kw)


def test_fast_path_refuses_other_roads():
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [100, 10]))
    road = Road(network=net)
    road.vehicles = [object(), object()]
    with pytest.raises(ValueError, match="straight lanes along"):
        sim._axis_lanes(road)
