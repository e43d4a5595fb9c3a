"""Two-car lane swaps simulated with highway-env's vehicle models (private: imports highway-env).

One *trial*: a straight two-lane road; the ego car starts in highway-env lane 0, the other
car in lane 1, and each must end in the other's lane. Both are highway-env ``IDMVehicle``s
(IDM car following + MOBIL lane changes) given a *route* into the goal lane, which puts
MOBIL into its mandatory-lane-change mode (change toward the route lane as soon as the new
follower would brake less than ``b_safe``). The ``Road`` is stepped directly, not through a
gym environment: no observation or reward is computed, which is about 20x faster.

Two behaviours:

* ``"stock"``: highway-env's IDM/MOBIL and its P-controller on the lateral offset, with the
  driver parameters randomised (below). Speeds converge and the cars often deadlock, so
  fewer trials end in a complete swap.
* ``"negotiate"`` (default): two additions on top. (1) A negotiation rule: one car is the
  *yielder*, the other the *asserter* (P(ego yields) = sigmoid((x_other - x_ego) / 3 m), so
  the car behind usually yields). Until it has changed lanes the asserter aims for the other
  car's speed + Δv, the yielder for the other's speed - Δv (speeds *relative* to the other
  car: offsets on each car's own desired speed can cancel and deadlock), and the yielder may
  not start its change before the asserter has crossed into its goal lane or the two are more
  than 25 m apart. (2) A minimum-jerk lateral reference 10τ³ - 15τ⁴ + 6τ⁵ over a per-driver
  manoeuvre time, tracked with feed-forward through highway-env's heading/steering cascade,
  which gives S-shaped, human-like lane changes instead of a jump in lateral speed followed
  by an exponential tail.

Lead-in: for the first ``lead_in`` seconds (2 s) neither car may change lanes (the negotiation
already adjusts speeds). Without it a quick MOBIL decision puts the first crossing within
the first 2 s, before any 20-step history exists (a third of the stock trials).

Per-car randomisation (highway-env's class constants are shadowed per instance):

=========================  ===============  ===============
parameter                  range            library default
=========================  ===============  ===============
IDM time gap T             U[0.4, 1.0] s    1.5 s
jam distance s0 (centres)  U[6, 8] m        10 m
max acceleration a         U[1.5, 3] m/s²   3
comfortable braking b      U[3, 5] m/s²     5 (|acc| clipped at 6)
IDM exponent δ             U[3.5, 4.5]      4
MOBIL b_safe               U[3, 5] m/s²     2
MOBIL decision period      U[0.2, 0.6] s    1 s
lateral time constant      U[0.6, 1.2] s    0.6 s (stock)
min-jerk manoeuvre time    U[2, 4] s        -
negotiation Δv             U[3, 7] m/s      -
=========================  ===============  ===============

With the library defaults no lane change ever happens from side-by-side starts (MOBIL's
check needs a ~40 m gap at 30 m/s). |acceleration| is clipped at each driver's own b.
Initial positions: x_ego = 25 + U[0, 10] m (highway-env ignores cars more than 5 m before a
lane's start, so x stays >= 0) and x_other - x_ego ~ U[-20, 20] m; initial and desired speeds
from the regime (see :data:`REGIMES`).

Three library caps would silently saturate high speeds and are lifted: the lanes' speed
limit (``speed_limit=None``; IDM clips its target speed to it), and ``MAX_SPEED`` (40 m/s ->
60 m/s). Velocities are recorded as ``speed · [cos(h + β), sin(h + β)]`` with the slip angle
β of highway-env's bicycle model, the velocity the car actually moves with
(``Vehicle.velocity`` omits β, and then vy disagrees with the motion of py by up to 0.4 m/s).

Recorded frame (the library's convention, also used by the highD loader): x forward, y to
the **left** (highway-env's y points right, so y = -y_highway). The ego starts on y = 0 and
changes lanes to the right, to y = -4 m; the other car goes from y = -4 m to y = 0.
"""

from __future__ import annotations

import os
from typing import Any

# Only matters if someone renders: "dummy" makes highway-env's viewer draw nothing.
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
from highway_env import utils
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

LANE_WIDTH = 4.0  # highway-env StraightLane.DEFAULT_WIDTH
ROAD_LENGTH = 2000.0  # long enough that no car reaches the end of the segment in a trial

#: Speed regimes. IDM's free-road term a(1 - (v/v0)^δ) never overshoots v0 and the asserter's
#: target is capped at v_cap, so speeds stay within [.., max(v_init, v0, v_cap)].
REGIMES: dict[str, dict[str, tuple[float, float] | float]] = {
    # in-distribution (train / test / extra): every |vx|, |vy| <= 35 m/s
    "in": {"v_init": (22.0, 32.0), "v0": (23.0, 33.0), "v_cap": 35.0},
    # out of distribution: all vx > 35 m/s (the window filter removes the few that dip below)
    "ood": {"v_init": (37.0, 44.0), "v0": (38.0, 45.0), "v_cap": 48.0},
}

BEHAVIOURS = ("negotiate", "stock")


def sample_driver(rng: np.random.RandomState) -> dict[str, float]:
    """One driver's parameters (ranges in the module docstring)."""
    return {
        "T": rng.uniform(0.4, 1.0),
        "s0": rng.uniform(6.0, 8.0),
        "a": rng.uniform(1.5, 3.0),
        "b": rng.uniform(3.0, 5.0),
        "delta": rng.uniform(3.5, 4.5),
        "b_safe": rng.uniform(3.0, 5.0),
        "lc_delay": rng.uniform(0.2, 0.6),
        "timer0": rng.uniform(0.0, 0.2),
        "tau_lat": rng.uniform(0.6, 1.2),
        "neg_dv": rng.uniform(3.0, 7.0),
        "lc_time": rng.uniform(2.0, 4.0),
    }


class SwapDriver(IDMVehicle):
    """An IDM/MOBIL car with its own driver parameters, a goal lane, and optional negotiation."""

    MAX_SPEED = 60.0  # highway-env's 40 m/s would clip the OoD regime

    def __init__(self, road, position, speed: float, desired_speed: float, goal_lane: int, driver: dict,
                 negotiate: bool, role: str, v_cap: float, minjerk: bool, lead_in: float = 0.0) -> None:
        super().__init__(road, position, heading=0.0, speed=speed, target_speed=desired_speed,
                         route=[("0", "1", goal_lane)], timer=driver["timer0"])
        self.goal_lane = goal_lane
        self.desired_speed = desired_speed
        self.negotiate = negotiate
        self.role = role
        self.v_cap = v_cap
        self.minjerk = minjerk
        self.lead_in = lead_in
        self.TIME_WANTED = driver["T"]
        self.DISTANCE_WANTED = driver["s0"]
        self.COMFORT_ACC_MAX = driver["a"]
        self.COMFORT_ACC_MIN = -driver["b"]
        self.ACC_MAX = driver["b"]
        self.DELTA = driver["delta"]
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = driver["b_safe"]
        self.LANE_CHANGE_DELAY = driver["lc_delay"]
        self.TAU_LATERAL = driver["tau_lat"]
        self.KP_LATERAL = 1.0 / driver["tau_lat"]
        self.neg_dv = driver["neg_dv"]
        self.lc_time = driver["lc_time"]
        self.v_floor = desired_speed - 8.0  # the yielder never slows below this
        self.partner: SwapDriver | None = None
        self._clock = 0.0
        self._ref_lane = self.lane_index
        self._ref_start = 0.0
        self._ref_offset = 0.0

    # -- negotiation ----------------------------------------------------------------------------
    def act(self, action=None) -> None:
        # no lane change during the lead-in, so every trial has a lane-keeping past to window
        allowed = self._clock >= self.lead_in
        if self.negotiate and self.partner is not None:
            other = self.partner
            if self.lane_index[2] == self.goal_lane:
                self.target_speed = self.desired_speed
            elif self.role == "assert":
                # open the gap by out-speeding the other car, then hold its speed while changing
                lead = other.speed + (self.neg_dv if self.target_lane_index[2] != self.goal_lane else 0.0)
                self.target_speed = min(self.v_cap, max(self.desired_speed, lead))
            else:
                other_done = other.lane_index[2] == other.goal_lane
                lag = other.speed - (0.0 if other_done else self.neg_dv)
                self.target_speed = max(self.v_floor, min(self.desired_speed, lag))
                # never cut across at the same time as a nearby asserter
                allowed = allowed and (other_done or abs(self.lane_distance_to(other)) > 25.0)
        self.enable_lane_change = allowed
        super().act(action)

    # -- minimum-jerk lateral reference ----------------------------------------------------------
    def step(self, dt: float) -> None:
        self._clock += dt
        super().step(dt)

    def steering_control(self, target_lane_index) -> float:
        if not self.minjerk:
            return super().steering_control(target_lane_index)
        lane = self.road.network.get_lane(target_lane_index)
        longitudinal, lateral = lane.local_coordinates(self.position)
        if target_lane_index != self._ref_lane:  # a new manoeuvre starts from the current offset
            self._ref_lane, self._ref_start, self._ref_offset = target_lane_index, self._clock, lateral
        tau = float(np.clip((self._clock - self._ref_start) / self.lc_time, 0.0, 1.0))
        shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.lc_time if tau < 1.0 else 0.0
        ref, dref = self._ref_offset * (1.0 - shape), -self._ref_offset * rate
        # highway-env's cascade (lateral speed -> heading -> heading rate -> steering) on the
        # tracking error, with the reference's rate as feed-forward
        lateral_speed = dref - self.KP_LATERAL * (lateral - ref)
        heading_cmd = np.arcsin(np.clip(lateral_speed / utils.not_zero(self.speed), -1, 1))
        heading_ref = lane.heading_at(longitudinal + self.speed * self.TAU_PURSUIT) + np.clip(
            heading_cmd, -np.pi / 4, np.pi / 4)
        heading_rate = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip = np.arcsin(np.clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate, -1, 1))
        return float(np.clip(np.arctan(2 * np.tan(slip)), -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))


def _state(car: SwapDriver) -> tuple[float, float, float, float]:
    """[px, py, vx, vy] in the library frame (y left), velocity including the slip angle."""
    beta = np.arctan(0.5 * np.tan(car.action["steering"]))
    vx = car.speed * np.cos(car.heading + beta)
    vy = car.speed * np.sin(car.heading + beta)
    # + 0.0 turns -0.0 into 0.0 (cosmetic, but it keeps printed data tidy)
    return float(car.position[0]), -float(car.position[1]) + 0.0, float(vx), -float(vy) + 0.0


def simulate_trial(seed: int, regime: dict[str, Any], behaviour: str = "negotiate", minjerk: bool | None = None,
                   n_record: int = 100, record_dt: float = 0.1, sim_hz: int = 20,
                   lead_in: float = 2.0) -> dict[str, Any]:
    """Simulate one swap.

    Args:
        seed: the trial's seed (all its randomness comes from ``RandomState(seed)``).
        regime: ``{"v_init": (lo, hi), "v0": (lo, hi), "v_cap": v}`` (see :data:`REGIMES`).
        behaviour: ``"negotiate"`` or ``"stock"``.
        minjerk: use the minimum-jerk lateral reference (default: with ``"negotiate"`` only).
        n_record: steps recorded, every ``record_dt`` seconds, simulated at ``sim_hz``.
        lead_in: seconds at the start during which neither car may change lanes.

    Returns:
        ``states`` ``[2, n_record, 4]`` (ego, other; px, py, vx, vy), ``crashed``, ``ego_yields``.
    """
    if behaviour not in BEHAVIOURS:
        raise ValueError(f"behaviour must be one of {BEHAVIOURS}, got {behaviour!r}")
    negotiate = behaviour == "negotiate"
    minjerk = negotiate if minjerk is None else bool(minjerk)
    rng = np.random.RandomState(seed)
    net = RoadNetwork.straight_road_network(lanes=2, length=ROAD_LENGTH, speed_limit=None)
    road = Road(network=net, np_random=rng, record_history=False)
    lanes = [net.get_lane(("0", "1", i)) for i in (0, 1)]
    x_ego = 25.0 + rng.uniform(0.0, 10.0)
    x_oth = x_ego + rng.uniform(-20.0, 20.0)
    ego_yields = bool(rng.uniform() < 1.0 / (1.0 + np.exp(-(x_oth - x_ego) / 3.0)))
    roles = ("yield", "assert") if ego_yields else ("assert", "yield")
    cars = []
    for lane_id, goal, x, role in ((0, 1, x_ego, roles[0]), (1, 0, x_oth, roles[1])):
        driver = sample_driver(rng)
        v = rng.uniform(*regime["v_init"])
        v0 = rng.uniform(*regime["v0"])
        cars.append(SwapDriver(road, lanes[lane_id].position(x, 0.0), v, v0, goal, driver, negotiate, role,
                               float(regime["v_cap"]), minjerk, lead_in))
    cars[0].partner, cars[1].partner = cars[1], cars[0]
    road.vehicles = cars
    sim_dt = 1.0 / sim_hz
    sub = int(round(record_dt / sim_dt))
    if sub < 1 or abs(sub * sim_dt - record_dt) > 1e-9:
        raise ValueError(f"record_dt={record_dt} must be a whole number of simulation steps 1/{sim_hz} s")
    states = np.empty((2, n_record, 4))
    crashed = False
    for k in range(n_record):
        for i, c in enumerate(cars):
            states[i, k] = _state(c)
        for _ in range(sub):
            road.act()
            road.step(sim_dt)
        crashed = crashed or any(c.crashed for c in cars)
    return {"states": states, "crashed": crashed, "ego_yields": ego_yields}


def simulate_many(seeds, regime, behaviour, minjerk, n_record, record_dt, sim_hz, lead_in) -> list[dict[str, Any]]:
    """:func:`simulate_trial` for each seed (the unit of work sent to a worker process)."""
    return [simulate_trial(int(s), regime, behaviour, minjerk, n_record, record_dt, sim_hz, lead_in) for s in seeds]
