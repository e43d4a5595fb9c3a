"""Two-car lane swaps simulated with highway-env's vehicle models (private: imports highway-env).

One *trial*: a straight two-lane road; the ego car starts in highway-env lane 0, the other
car in lane 1, and each must end in the other's lane. Both are highway-env ``IDMVehicle``s
(IDM car following + MOBIL lane changes) given a *route* into the goal lane, which puts
MOBIL into its mandatory-lane-change mode (change toward the route lane as soon as the new
follower would brake less than ``b_safe``). The ``Road`` is stepped directly, not through a
gym environment: no observation or reward is computed, which is about 20x faster. The cars'
per-step methods are then re-implemented on Python floats and fused (:class:`_FastCar`,
another ~10x): the same simulation bit for bit as highway-env's own methods
(:class:`SwapDriver`, ``simulate_trial(..., reference=True)``), which the tests check.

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

import math
import os
from typing import Any

# Only matters if someone renders: "dummy" makes highway-env's viewer draw nothing.
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
from highway_env import utils
from highway_env.road.lane import StraightLane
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
        self._negotiate()
        super().act(action)

    def _negotiate(self) -> None:
        """Set this step's target speed and whether a lane change may start (before IDM/MOBIL act)."""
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


# -- the fast path ------------------------------------------------------------------------------
# highway-env spends most of a trial on numpy-scalar overhead and generic dispatch: np.clip on
# floats, 2-vectors built for dot products with the lane axes, np.linalg.norm, polygons, lane
# look-ups, a dozen small methods per car and step. _FastCar steps the two cars of
# simulate_trial's road (one segment of StraightLanes along +x, no other objects) with the same
# floating-point operations in the same order, on Python floats, in a few fused methods.
# Kept on numpy, called with the same arguments as highway-env does (numpy may use its own SIMD
# kernels, which can differ from the math module in the last bit on some CPUs): every
# transcendental (tan, arctan, arcsin, cos, sin, power) and desired_gap's dot product (BLAS,
# possibly with fused multiply-adds). Exact in Python: + - * / %, abs, min/max, sqrt (correctly
# rounded everywhere), and the lane coordinates: along direction (1, 0) numpy's
# dot(position - start, direction) is 0.0 + (x - x_start) (its products with 1 and 0 are exact).
# Where only a comparison's outcome matters (the collision pre-checks), a Python estimate decides
# when it is 1e-6 away from the threshold and highway-env's own code decides otherwise.
# tests/datasets/test_highway_sim_fast.py checks states, crashed and ego_yields bit for bit
# against SwapDriver (highway-env's methods) over hundreds of trials.

_PI, _TWO_PI, _QUARTER_PI = np.pi, 2 * np.pi, np.pi / 4
_tan, _arctan, _arcsin, _cos, _sin, _power, _dot = np.tan, np.arctan, np.arcsin, np.cos, np.sin, np.power, np.dot
_MARGIN = 1e-6  # metres; the pre-checks' rounding errors are < 1e-8 m for |x|, |y| < 1e4 m


def _not_zero(x: float, eps: float = 1e-2) -> float:
    """``highway_env.utils.not_zero``."""
    if abs(x) > eps:
        return x
    elif x >= 0:
        return eps
    else:
        return -eps


def _axis_lanes(road: Road) -> list[tuple[float, float, float, float, float]]:
    """(start x, start y, length, width, VEHICLE_LENGTH) of each lane, in lane-id order, for a road
    the fast path covers: two cars on one segment of straight lanes along +x, no speed limit."""
    edges = [lanes for tos in road.network.graph.values() for lanes in tos.values()]
    if len(edges) != 1 or len(road.vehicles) != 2 or road.objects \
            or getattr(road, "neighbour_vehicles_connected_lanes", False):
        raise ValueError("the fast simulation needs two cars on one road segment and nothing else")
    out = []
    for lane in edges[0]:
        if not (type(lane) is StraightLane and lane.direction.tolist() == [1.0, 0.0]
                and lane.direction_lateral.tolist() == [0.0, 1.0] and float(lane.heading) == 0.0
                and lane.speed_limit is None and not lane.forbidden):
            raise ValueError(f"the fast simulation needs straight lanes along +x; got {lane!r}")
        out.append((float(lane.start[0]), float(lane.start[1]), float(lane.length), float(lane.width),
                    float(lane.VEHICLE_LENGTH)))
    return out


class _LeftRoad(Exception):
    """A car reached the end of its lane, where highway-env's follow_road takes over (not fast)."""


class _FastCar:
    """One :class:`SwapDriver`'s parameters and state as Python floats (lanes as ids), stepped
    with highway-env's arithmetic (see the comment above) by :func:`_simulate_fast`."""

    __slots__ = ("car", "lanes", "goal", "desired_speed", "negotiate", "asserts", "v_cap", "v_floor", "neg_dv",
                 "minjerk", "lead_in", "lc_time", "a", "acc_max", "delta", "s0", "T", "two_sqrt_ab", "b_safe",
                 "lc_delay", "kp_lat", "kp_heading", "max_steer", "max_speed", "min_speed", "half_len", "half_width",
                 "diagonal", "x", "y", "heading", "speed", "lane", "target", "target_speed", "enable_lane_change",
                 "timer", "clock", "steering", "acc", "beta", "crashed", "impact", "ref_lane", "ref_start",
                 "ref_offset", "_dir")

    def __init__(self, car: SwapDriver, lanes) -> None:
        self.car, self.lanes = car, lanes
        self.goal, self.desired_speed, self.negotiate = car.goal_lane, car.desired_speed, car.negotiate
        self.asserts, self.v_cap, self.v_floor, self.neg_dv = car.role == "assert", car.v_cap, car.v_floor, car.neg_dv
        self.minjerk, self.lead_in, self.lc_time = car.minjerk, car.lead_in, car.lc_time
        self.a, self.acc_max, self.delta = car.COMFORT_ACC_MAX, car.ACC_MAX, car.DELTA
        self.s0, self.T = car.DISTANCE_WANTED, car.TIME_WANTED
        self.two_sqrt_ab = 2 * math.sqrt(-car.COMFORT_ACC_MAX * car.COMFORT_ACC_MIN)
        self.b_safe, self.lc_delay = car.LANE_CHANGE_MAX_BRAKING_IMPOSED, car.LANE_CHANGE_DELAY
        self.kp_lat, self.kp_heading, self.max_steer = car.KP_LATERAL, car.KP_HEADING, car.MAX_STEERING_ANGLE
        self.max_speed, self.min_speed = car.MAX_SPEED, car.MIN_SPEED
        self.half_len, self.half_width, self.diagonal = car.LENGTH / 2, car.WIDTH / 2, float(car.diagonal)
        self.x, self.y = (float(v) for v in car.position)
        self.heading, self.speed, self.target_speed = float(car.heading), float(car.speed), float(car.target_speed)
        self.lane, self.target = car.lane_index[2], car.target_lane_index[2]
        self.enable_lane_change, self.timer, self.clock = car.enable_lane_change, car.timer, car._clock
        self.steering, self.acc = float(car.action["steering"]), float(car.action["acceleration"])
        self.beta = float(np.arctan(0.5 * np.tan(self.steering)))  # as _state computes it
        self.crashed, self.impact = car.crashed, None if car.impact is None else tuple(car.impact.tolist())
        self.ref_lane, self.ref_start, self.ref_offset = car._ref_lane[2], car._ref_start, car._ref_offset
        self._dir = None  # (cos h, sin h, np.array([cos h, sin h])) of the current heading

    def state(self) -> tuple[float, float, float, float]:
        """[px, py, vx, vy] as :func:`_state` computes them (beta: the last step's slip angle)."""
        h = self.heading + self.beta
        return self.x, -self.y + 0.0, self.speed * float(_cos(h)), -(self.speed * float(_sin(h))) + 0.0

    # -- IDM ------------------------------------------------------------------------------------
    def front_rear(self, other: _FastCar, lane: int) -> tuple[_FastCar | None, _FastCar | None]:
        """``Road.neighbour_vehicles(self, lane)``: the other car or None, as front and as rear."""
        sx, sy, length, width, vlen = self.lanes[lane]
        s_v, lat_v = (other.x - sx) + 0.0, (other.y - sy) + 0.0
        if not (abs(lat_v) <= width / 2 + 1 and -vlen <= s_v < length + vlen):  # AbstractLane.on_lane
            return None, None
        s = (self.x - sx) + 0.0
        return (other if s <= s_v else None), (other if s_v < s else None)

    def accel(self, ego: _FastCar | None, front: _FastCar | None = None) -> float:
        """``IDMVehicle.acceleration``: ego's IDM command behind front, with this car's parameters."""
        if ego is None:
            return 0
        speed = ego.speed
        acceleration = self.a * (1 - float(_power((0 if 0 > speed else speed) / abs(_not_zero(ego.target_speed)),
                                                  self.delta)))
        if front is not None:
            sx = ego.lanes[ego.lane][0]
            d = ((front.x - sx) + 0.0) - ((ego.x - sx) + 0.0)  # ego.lane_distance_to(front)
            acceleration -= self.a * float(_power(self.gap(ego, front) / _not_zero(d), 2))
        return acceleration

    def gap(self, ego: _FastCar, front: _FastCar) -> float:
        """``IDMVehicle.desired_gap`` (projected), with this car's parameters."""
        ce, se, dir_e = ego.direction()
        cf, sf, _ = front.direction()
        ve, vf = ego.speed, front.speed
        # (velocity = speed * direction, element by element); the dot stays numpy's
        dv = float(_dot(np.array([ve * ce - vf * cf, ve * se - vf * sf]), dir_e))
        return self.s0 + ve * self.T + ve * dv / self.two_sqrt_ab

    def direction(self):
        d = self._dir
        if d is None:
            c, s = _cos(self.heading), _sin(self.heading)  # RoadObject.direction
            d = self._dir = (float(c), float(s), np.array([c, s]))
        return d

    # -- act: SwapDriver's negotiation, then IDMVehicle.act --------------------------------------
    def act(self, other: _FastCar) -> None:
        allowed = self.clock >= self.lead_in
        if self.negotiate:
            if self.lane == self.goal:
                self.target_speed = self.desired_speed
            elif self.asserts:
                lead = other.speed + (self.neg_dv if self.target != self.goal else 0.0)
                self.target_speed = min(self.v_cap, max(self.desired_speed, lead))
            else:
                other_done = other.lane == other.goal
                lag = other.speed - (0.0 if other_done else self.neg_dv)
                self.target_speed = max(self.v_floor, min(self.desired_speed, lag))
                sx = self.lanes[self.lane][0]
                allowed = allowed and (other_done or abs(((other.x - sx) + 0.0) - ((self.x - sx) + 0.0)) > 25.0)
        self.enable_lane_change = allowed
        if self.crashed:
            return
        sx, _, length, _, vlen = self.lanes[self.target]
        if (self.x - sx) + 0.0 > length - vlen / 2:  # ControlledVehicle.follow_road
            raise _LeftRoad
        if allowed:
            self.change_lane_policy(other)
        # steering: SwapDriver.steering_control (min-jerk) or ControlledVehicle's (stock)
        target, clock, speed = self.target, self.clock, self.speed
        lateral = (self.y - self.lanes[target][1]) + 0.0
        if self.minjerk:
            if target != self.ref_lane:
                self.ref_lane, self.ref_start, self.ref_offset = target, clock, lateral
            tau = (clock - self.ref_start) / self.lc_time
            tau = 0.0 if tau < 0.0 else (1.0 if tau > 1.0 else tau)  # np.clip: NaN passes
            shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.lc_time if tau < 1.0 else 0.0
            ref, dref = self.ref_offset * (1.0 - shape), -self.ref_offset * rate
            lateral_speed = dref - self.kp_lat * (lateral - ref)
        else:
            lateral_speed = -self.kp_lat * lateral
        speed = _not_zero(speed)
        u = lateral_speed / speed
        heading_command = float(_arcsin(-1.0 if u < -1.0 else (1.0 if u > 1.0 else u)))
        c = -_QUARTER_PI if heading_command < -_QUARTER_PI else (
            _QUARTER_PI if heading_command > _QUARTER_PI else heading_command)
        h = 0.0 + c - self.heading  # the lane's heading (0.0) + the clipped command
        u = self.half_len / speed * (self.kp_heading * (((h + _PI) % _TWO_PI) - _PI))  # utils.wrap_to_pi
        slip_angle = float(_arcsin(-1.0 if u < -1.0 else (1.0 if u > 1.0 else u)))
        steering = float(_arctan(2 * float(_tan(slip_angle))))
        m = self.max_steer
        self.steering = -m if steering < -m else (m if steering > m else steering)
        # IDM on the current lane, and on the target lane while changing
        front, _ = self.front_rear(other, self.lane)
        acceleration = self.accel(self, front)
        if self.lane != target:
            front, _ = self.front_rear(other, target)
            acceleration = min(acceleration, self.accel(self, front))
        m = self.acc_max
        self.acc = -m if acceleration < -m else (m if acceleration > m else acceleration)

    def change_lane_policy(self, other: _FastCar) -> None:
        """``IDMVehicle.change_lane_policy`` and ``mobil`` with a route (MOBIL's mandatory mode)."""
        if self.lane != self.target:
            # abort if the other car is changing into the same lane within the desired gap ahead
            if other.lane != self.target and other.target == self.target:
                sx = self.lanes[self.lane][0]
                d = ((other.x - sx) + 0.0) - ((self.x - sx) + 0.0)
                if 0 < d < self.gap(self, other):
                    self.target = self.lane
            return
        if not self.lc_delay < self.timer:  # utils.do_every
            return
        self.timer = 0
        for lane in (self.lane - 1, self.lane + 1):  # RoadNetwork.side_lanes
            if not 0 <= lane < len(self.lanes):
                continue
            sx, sy, length, width, vlen = self.lanes[lane]
            s, r = (self.x - sx) + 0.0, (self.y - sy) + 0.0
            if not (abs(r) <= 2 * width and 0 <= s < length + vlen) or abs(self.speed) < 1:  # is_reachable_from
                continue
            # mobil: the new follower's braking, the direction of the route, then our own braking
            new_preceding, new_following = self.front_rear(other, lane)
            if self.accel(new_following, self) < -self.b_safe:
                continue
            a, b = lane - self.target, self.goal - self.target
            if (a > 0) - (a < 0) != (b > 0) - (b < 0):  # np.sign
                continue
            if not self.accel(self, new_preceding) < -self.b_safe:
                self.target = lane

    # -- step: SwapDriver.step, IDMVehicle.step, Vehicle.step ------------------------------------
    def step(self, dt: float) -> None:
        self.clock += dt
        self.timer += dt
        speed = self.speed
        steering, acc = (0.0, -1.0 * speed) if self.crashed else (self.steering, self.acc)  # clip_actions
        if speed > self.max_speed:
            acc = min(acc, 1.0 * (self.max_speed - speed))
        elif speed < self.min_speed:
            acc = max(acc, 1.0 * (self.min_speed - speed))
        self.steering, self.acc = steering, acc
        beta = float(_arctan(1 / 2 * float(_tan(steering))))
        heading = self.heading
        x = self.x + speed * float(_cos(heading + beta)) * dt
        y = self.y + speed * float(_sin(heading + beta)) * dt
        if self.impact is not None:
            x, y = x + self.impact[0], y + self.impact[1]
            self.crashed, self.impact = True, None
        heading = heading + speed * float(_sin(beta)) / self.half_len * dt
        self.x, self.y, self.heading, self.speed, self.beta, self._dir = x, y, heading, speed + acc * dt, beta, None
        self.lane = self.closest_lane(x, y, heading)  # Vehicle.on_state_update

    def closest_lane(self, x: float, y: float, heading: float) -> int:
        """``RoadNetwork.get_closest_lane_index``: the first lane of least distance_with_heading."""
        angle = 1.0 * abs(((heading - 0.0 + _PI) % _TWO_PI) - _PI)  # every lane's heading is 0.0
        best = best_d = None
        for i, (sx, sy, length, _, _) in enumerate(self.lanes):
            s = (x - sx) + 0.0
            past, before = s - length, 0 - s  # max(past, 0) and max(before, 0) as Python's max
            d = abs((y - sy) + 0.0) + (0 if 0 > past else past) + (0 if 0 > before else before) + angle
            if d != d:  # np.argmin returns the first NaN
                return i
            if best is None or d < best_d:
                best, best_d = i, d
        return best

    # -- collisions -----------------------------------------------------------------------------
    def collide(self, other: _FastCar, dt: float) -> None:
        """``RoadObject.handle_collisions(self, other, dt)``, with both its checks decided in Python
        when the answer is "no contact now or within dt" by more than _MARGIN, else highway-env's."""
        dx, dy = other.x - self.x, other.y - self.y
        r = (self.diagonal + other.diagonal) / 2 + self.speed * dt
        if r >= 0 and dx * dx + dy * dy > (r + _MARGIN) * (r + _MARGIN):  # the spherical pre-check
            return
        if self._separated(other, dt):
            return
        for fast in (self, other):  # impact is None between steps
            car = fast.car
            car.position[0], car.position[1] = fast.x, fast.y
            car.heading, car.speed, car.crashed, car.impact = fast.heading, fast.speed, fast.crashed, None
        self.car.handle_collisions(other.car, dt)
        for fast in (self, other):
            fast.crashed = fast.car.crashed
            fast.impact = None if fast.car.impact is None else tuple(fast.car.impact.tolist())

    def _separated(self, other: _FastCar, dt: float) -> bool:
        """Whether utils.are_polygons_intersecting(polygons, displacements) surely returns
        (False, False, None): some edge normal of either rectangle separates them by more than
        _MARGIN even after sweeping self by its relative displacement over dt."""
        x, y, ox, oy = self.x, self.y, other.x, other.y
        if not (abs(x) < 1e4 and abs(y) < 1e4 and abs(ox) < 1e4 and abs(oy) < 1e4):
            return False
        ca, sa = math.cos(self.heading), math.sin(self.heading)  # only an estimate: any last bit will do
        cb, sb = math.cos(other.heading), math.sin(other.heading)
        # displacement_a - displacement_b, with velocity = speed * (cos h, sin h)
        wx = (self.speed * ca - other.speed * cb) * dt
        wy = (self.speed * sa - other.speed * sb) * dt
        la, wa, lb, wb = self.half_len, self.half_width, other.half_len, other.half_width
        for nx, ny in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
            # half extents of each rectangle projected on the axis, and the centres' projections
            ha = la * abs(ca * nx + sa * ny) + wa * abs(-sa * nx + ca * ny)
            hb = lb * abs(cb * nx + sb * ny) + wb * abs(-sb * nx + cb * ny)
            pa, pb = x * nx + y * ny, ox * nx + oy * ny
            vp = nx * wx + ny * wy
            min_a, max_a = pa - ha + min(vp, 0.0), pa + ha + max(vp, 0.0)
            if pb - hb - max_a > _MARGIN or min_a - (pb + hb) > _MARGIN:
                return True
        return False


def _simulate_fast(road: Road, n_record: int, sub: int, dt: float) -> tuple[tuple[list, list], bool]:
    """simulate_trial's loop (Road.act then Road.step, ``sub`` times per record) on _FastCars."""
    lanes = _axis_lanes(road)
    a, b = (_FastCar(car, lanes) for car in road.vehicles)
    rows: tuple[list, list] = ([], [])
    crashed = False
    for _ in range(n_record):
        rows[0].append(a.state())
        rows[1].append(b.state())
        for _ in range(sub):
            a.act(b)
            b.act(a)
            a.step(dt)
            b.step(dt)
            a.collide(b, dt)
        crashed = crashed or a.crashed or b.crashed
    return rows, crashed


def _state(car: SwapDriver) -> tuple[float, float, float, float]:
    """[px, py, vx, vy] in the library frame (y left), velocity including the slip angle."""
    beta = np.arctan(0.5 * np.tan(car.action["steering"]))  # Vehicle.step's
    vx = car.speed * np.cos(car.heading + beta)
    vy = car.speed * np.sin(car.heading + beta)
    # + 0.0 turns -0.0 into 0.0 (cosmetic, but it keeps printed data tidy)
    return float(car.position[0]), -float(car.position[1]) + 0.0, float(vx), -float(vy) + 0.0


def _setup(seed: int, regime: dict[str, Any], behaviour: str, minjerk: bool | None,
           lead_in: float) -> tuple[Road, bool]:
    """The trial's road with its two cars (ego first) at their initial state, and ``ego_yields``."""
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
    return road, ego_yields


def simulate_trial(seed: int, regime: dict[str, Any], behaviour: str = "negotiate", minjerk: bool | None = None,
                   n_record: int = 100, record_dt: float = 0.1, sim_hz: int = 20,
                   lead_in: float = 2.0, *, reference: bool = False) -> dict[str, Any]:
    """Simulate one swap.

    Args:
        seed: the trial's seed (all its randomness comes from ``RandomState(seed)``).
        regime: ``{"v_init": (lo, hi), "v0": (lo, hi), "v_cap": v}`` (see :data:`REGIMES`).
        behaviour: ``"negotiate"`` or ``"stock"``.
        minjerk: use the minimum-jerk lateral reference (default: with ``"negotiate"`` only).
        n_record: steps recorded, every ``record_dt`` seconds, simulated at ``sim_hz``.
        lead_in: seconds at the start during which neither car may change lanes.
        reference: step the cars with highway-env's own methods (:class:`SwapDriver`, ~10x slower)
            instead of :class:`_FastCar`; the result is the same bit for bit (for tests). A trial
            that reaches the end of the road (only far beyond 10 s) is run this way too.

    Returns:
        ``states`` ``[2, n_record, 4]`` (ego, other; px, py, vx, vy), ``crashed``, ``ego_yields``.
    """
    road, ego_yields = _setup(seed, regime, behaviour, minjerk, lead_in)
    sim_dt = 1.0 / sim_hz
    sub = int(round(record_dt / sim_dt))
    if sub < 1 or abs(sub * sim_dt - record_dt) > 1e-9:
        raise ValueError(f"record_dt={record_dt} must be a whole number of simulation steps 1/{sim_hz} s")
    if not reference:
        try:
            rows, crashed = _simulate_fast(road, n_record, sub, sim_dt)
        except _LeftRoad:
            return simulate_trial(seed, regime, behaviour, minjerk, n_record, record_dt, sim_hz, lead_in,
                                  reference=True)
    else:
        cars = road.vehicles
        rows, crashed = ([], []), False
        for _ in range(n_record):
            for c, r in zip(cars, rows):
                r.append(_state(c))
            for _ in range(sub):
                road.act()
                road.step(sim_dt)
            crashed = crashed or any(c.crashed for c in cars)
    states = np.array(rows, dtype=np.float64).reshape(2, n_record, 4)
    return {"states": states, "crashed": crashed, "ego_yields": ego_yields}


def simulate_many(seeds, regime, behaviour, minjerk, n_record, record_dt, sim_hz, lead_in) -> list[dict[str, Any]]:
    """:func:`simulate_trial` for each seed (the unit of work sent to a worker process)."""
    return [simulate_trial(int(s), regime, behaviour, minjerk, n_record, record_dt, sim_hz, lead_in) for s in seeds]
