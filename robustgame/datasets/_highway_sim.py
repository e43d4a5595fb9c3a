"""Two-car lane swaps simulated with highway-env's vehicle models (private: imports highway-env).

One *trial*: a straight two-lane road; the ego car starts in highway-env lane 0, the other
car in lane 1, and each must end in the other's lane. Both are highway-env ``IDMVehicle``s
(IDM car following + MOBIL lane changes) given a *route* into the goal lane, which puts
MOBIL into its mandatory-lane-change mode (change toward the route lane as soon as the new
follower would brake less than ``b_safe``). The ``Road`` is stepped directly, not through a
gym environment: no observation or reward is computed, which is about 20x faster. The cars'
per-step methods are then re-implemented on Python floats (:class:`_FastSwapDriver`, another
~5x): the same simulation bit for bit as highway-env's own methods (:class:`SwapDriver`,
``simulate_trial(..., reference=True)``), which the tests check.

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
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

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
# highway-env spends most of a trial on numpy-scalar overhead: np.clip on floats, 2-vectors built
# for dot products with the lane axes, np.linalg.norm, polygons, lane look-ups. _FastSwapDriver
# re-implements the methods a trial calls with the same floating-point operations in the same
# order, on Python floats, for lanes that are StraightLanes along +x (simulate_trial's road).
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


def _clip(x, lo, hi):
    """``np.clip`` of one float, same value: the bound only when strictly outside, NaN passes."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


def _wrap_to_pi(x: float) -> float:
    """``highway_env.utils.wrap_to_pi`` (Python's float % is numpy's remainder: same result)."""
    return ((x + _PI) % _TWO_PI) - _PI


def _not_zero(x: float, eps: float = 1e-2) -> float:
    """``highway_env.utils.not_zero``."""
    if abs(x) > eps:
        return x
    elif x >= 0:
        return eps
    else:
        return -eps


class _AxisLane:
    """The constants of one StraightLane along +x that the fast path reads, as Python floats."""

    __slots__ = ("index", "lane", "sx", "sy", "length", "width", "heading", "forbidden", "vlen")

    def __init__(self, index, lane) -> None:
        lat = lane.direction_lateral.tolist() if type(lane) is StraightLane else None
        if lat is None or lane.direction.tolist() != [1.0, 0.0] or lat != [0.0, 1.0] or float(lane.heading) != 0.0:
            raise ValueError(f"the fast simulation needs straight lanes along +x; lane {index} is {lane!r}")
        self.index, self.lane = index, lane
        self.sx, self.sy = (float(v) for v in lane.start)
        self.length, self.width = float(lane.length), float(lane.width)
        self.heading = float(lane.heading)
        self.forbidden = lane.forbidden
        self.vlen = float(lane.VEHICLE_LENGTH)


def _pos(obj) -> tuple[float, float]:
    """An object's position as Python floats (a fast car keeps them cached)."""
    xy = getattr(obj, "_xy", None)
    return xy if xy is not None else tuple(obj.position.tolist())


class _FastSwapDriver(SwapDriver):
    """:class:`SwapDriver` with highway-env's per-step methods re-implemented without numpy-scalar
    overhead: the same simulation, bit for bit (see the comment above)."""

    def __init__(self, road, *args, **kwargs) -> None:
        super().__init__(road, *args, **kwargs)
        # every lane, in RoadNetwork.graph order (get_closest_lane_index's order, first minimum wins)
        self._ordered = [_AxisLane((f, t, i), lane) for f, tos in road.network.graph.items()
                         for t, lanes in tos.items() for i, lane in enumerate(lanes)]
        self._by_index = {g.index: g for g in self._ordered}
        self._by_lane = {id(g.lane): g for g in self._ordered}
        self._xy = tuple(self.position.tolist())  # == self.position, updated together in step()
        self._dir = None  # (cos h, sin h, np.array([cos h, sin h])) of the current heading
        self._beta = None  # (steering, slip angle) of the last step, for _state()

    # -- geometry -------------------------------------------------------------------------------
    def _geom(self, lane_index) -> _AxisLane:
        g = self._by_index.get(lane_index)
        if g is None:  # e.g. an id of None: RoadNetwork.get_lane's own lookup
            g = self._by_lane[id(self.road.network.get_lane(lane_index))]
        return g

    def _direction(self):
        d = self._dir
        if d is None:
            c, s = _cos(self.heading), _sin(self.heading)  # RoadObject.direction
            d = self._dir = (c, s, np.array([c, s]))
        return d

    def lane_distance_to(self, other, lane=None) -> float:
        if not other:
            return np.nan
        if not lane:
            lane = self.lane
        g = self._by_lane.get(id(lane))
        if g is None:
            return super().lane_distance_to(other, lane)
        return ((_pos(other)[0] - g.sx) + 0.0) - ((self._xy[0] - g.sx) + 0.0)

    def _neighbours(self, lane_index=None):
        """``Road.neighbour_vehicles(self, lane_index)``."""
        road = self.road
        lane_index = lane_index or self.lane_index
        if not lane_index:
            return None, None
        if getattr(road, "neighbour_vehicles_connected_lanes", False):
            return road.neighbour_vehicles(self, lane_index)
        g = self._geom(lane_index)
        sx, sy = g.sx, g.sy
        s = (self._xy[0] - sx) + 0.0
        s_front = s_rear = None
        v_front = v_rear = None
        half = g.width / 2 + 1  # AbstractLane.on_lane(..., margin=1)
        lo, hi = -g.vlen, g.length + g.vlen
        for v in road.vehicles + road.objects:
            if v is self or (type(v) is not _FastSwapDriver and isinstance(v, Landmark)):
                continue
            x, y = _pos(v)
            s_v, lat_v = (x - sx) + 0.0, (y - sy) + 0.0
            if not (abs(lat_v) <= half and lo <= s_v < hi):
                continue
            s_v += 0
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        return v_front, v_rear

    # -- IDM ------------------------------------------------------------------------------------
    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if not ego_vehicle or (type(ego_vehicle) is not _FastSwapDriver and not isinstance(ego_vehicle, Vehicle)):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            ego_target_speed = np.clip(ego_target_speed, 0, lane.speed_limit)
        speed = ego_vehicle.speed
        acceleration = self.COMFORT_ACC_MAX * (
            1 - _power((0 if 0 > speed else speed) / abs(_not_zero(ego_target_speed)), self.DELTA))
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * _power(
                self.desired_gap(ego_vehicle, front_vehicle) / _not_zero(d), 2)
        return acceleration

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        if not (projected and type(ego_vehicle) is _FastSwapDriver and type(front_vehicle) is _FastSwapDriver):
            return super().desired_gap(ego_vehicle, front_vehicle, projected)
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        ce, se, dir_e = ego_vehicle._direction()
        cf, sf, _ = front_vehicle._direction()
        ve, vf = ego_vehicle.speed, front_vehicle.speed
        # (velocity = speed * direction, element by element); the dot stays numpy's
        dv = _dot(np.array([ve * ce - vf * cf, ve * se - vf * sf]), dir_e)
        return self.DISTANCE_WANTED + ve * self.TIME_WANTED + ve * dv / (2 * math.sqrt(ab))

    # -- MOBIL ----------------------------------------------------------------------------------
    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index:
            if self.lane_index[:2] == self.target_lane_index[:2]:
                for v in self.road.vehicles:
                    if (v is not self and v.lane_index != self.target_lane_index
                            and isinstance(v, ControlledVehicle) and v.target_lane_index == self.target_lane_index):
                        d = self.lane_distance_to(v)
                        d_star = self.desired_gap(self, v)
                        if 0 < d < d_star:
                            self.target_lane_index = self.lane_index
                            break
            return
        if not self.LANE_CHANGE_DELAY < self.timer:  # utils.do_every
            return
        self.timer = 0
        x, y = self._xy
        for lane_index in self.road.network.side_lanes(self.lane_index):
            g = self._geom(lane_index)  # AbstractLane.is_reachable_from
            if g.forbidden:
                continue
            s, r = (x - g.sx) + 0.0, (y - g.sy) + 0.0
            if not (abs(r) <= 2 * g.width and 0 <= s < g.length + g.vlen):
                continue
            if abs(self.speed) < 1:
                continue
            if self.mobil(lane_index):
                self.target_lane_index = lane_index

    def mobil(self, lane_index) -> bool:
        # acceleration() and _neighbours() have no side effects: the values highway-env computes
        # but does not use on the branch taken are skipped
        new_preceding, new_following = self._neighbours(lane_index)
        new_following_pred_a = self.acceleration(ego_vehicle=new_following, front_vehicle=self)
        if new_following_pred_a < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
            return False
        self_pred_a = self.acceleration(ego_vehicle=self, front_vehicle=new_preceding)
        if self.route and self.route[0][2] is not None:
            a, b = lane_index[2] - self.target_lane_index[2], self.route[0][2] - self.target_lane_index[2]
            if (a > 0) - (a < 0) != (b > 0) - (b < 0):  # np.sign
                return False
            elif self_pred_a < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
                return False
        else:
            new_following_a = self.acceleration(ego_vehicle=new_following, front_vehicle=new_preceding)
            old_preceding, old_following = self._neighbours()
            self_a = self.acceleration(ego_vehicle=self, front_vehicle=old_preceding)
            old_following_a = self.acceleration(ego_vehicle=old_following, front_vehicle=self)
            old_following_pred_a = self.acceleration(ego_vehicle=old_following, front_vehicle=old_preceding)
            jerk = self_pred_a - self_a + self.POLITENESS * (
                new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
            if jerk < self.LANE_CHANGE_MIN_ACC_GAIN:
                return False
        return True

    # -- act: SwapDriver's negotiation, then IDMVehicle.act --------------------------------------
    def act(self, action=None) -> None:
        self._negotiate()
        if self.crashed:
            return
        action = {}
        g = self._geom(self.target_lane_index)  # follow_road: only at the end of the lane
        if (self._xy[0] - g.sx) + 0.0 > g.length - g.vlen / 2:
            ControlledVehicle.follow_road(self)
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = _clip(self.steering_control(self.target_lane_index),
                                   -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        front_vehicle, rear_vehicle = self._neighbours(self.lane_index)
        acceleration = self.acceleration(self, front_vehicle, rear_vehicle)
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self._neighbours(self.target_lane_index)
            acceleration = min(acceleration, self.acceleration(self, front_vehicle, rear_vehicle))
        action["acceleration"] = _clip(acceleration, -self.ACC_MAX, self.ACC_MAX)
        self.action = action  # Vehicle.act

    # -- lateral control ------------------------------------------------------------------------
    def _heading_cascade(self, lane_heading: float, lateral_speed: float) -> float:
        """ControlledVehicle.steering_control from the lateral-speed command on."""
        speed = _not_zero(self.speed)
        u = lateral_speed / speed
        heading_command = float(_arcsin(-1.0 if u < -1.0 else (1.0 if u > 1.0 else u)))
        c = -_QUARTER_PI if heading_command < -_QUARTER_PI else (
            _QUARTER_PI if heading_command > _QUARTER_PI else heading_command)
        heading_rate_command = self.KP_HEADING * _wrap_to_pi(lane_heading + c - self.heading)
        u = self.LENGTH / 2 / speed * heading_rate_command
        slip_angle = float(_arcsin(-1.0 if u < -1.0 else (1.0 if u > 1.0 else u)))
        steering_angle = float(_arctan(2 * float(_tan(slip_angle))))
        return _clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)

    def steering_control(self, target_lane_index) -> float:
        g = self._geom(target_lane_index)
        lateral = (self._xy[1] - g.sy) + 0.0
        if not self.minjerk:
            return self._heading_cascade(g.heading, -self.KP_LATERAL * lateral)
        if target_lane_index != self._ref_lane:
            self._ref_lane, self._ref_start, self._ref_offset = target_lane_index, self._clock, lateral
        tau = float(_clip((self._clock - self._ref_start) / self.lc_time, 0.0, 1.0))
        shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.lc_time if tau < 1.0 else 0.0
        ref, dref = self._ref_offset * (1.0 - shape), -self._ref_offset * rate
        return self._heading_cascade(g.heading, dref - self.KP_LATERAL * (lateral - ref))

    # -- step: SwapDriver.step, IDMVehicle.step, Vehicle.step ------------------------------------
    def step(self, dt: float) -> None:
        self._clock += dt
        self.timer += dt
        self.clip_actions()
        delta_f = self.action["steering"]
        beta = float(_arctan(1 / 2 * float(_tan(delta_f))))
        self._beta = (delta_f, beta)
        heading_beta = self.heading + beta
        speed = self.speed
        x, y = self._xy
        x = x + speed * float(_cos(heading_beta)) * dt
        y = y + speed * float(_sin(heading_beta)) * dt
        if self.impact is not None:
            x = float(x + self.impact[0])
            y = float(y + self.impact[1])
            self.crashed = True
            self.impact = None
        position = self.position
        position[0] = x
        position[1] = y
        self._xy = (x, y)
        self.heading += speed * float(_sin(beta)) / (self.LENGTH / 2) * dt
        self._dir = None
        self.speed = speed + self.action["acceleration"] * dt
        self.on_state_update()

    def on_state_update(self) -> None:
        if not self.road:
            return
        # RoadNetwork.get_closest_lane_index: the first lane of least distance_with_heading
        x, y = self._xy
        heading = self.heading
        best = best_d = None
        for g in self._ordered:
            s, r = (x - g.sx) + 0.0, (y - g.sy) + 0.0
            past, before = s - g.length, 0 - s  # max(past, 0) and max(before, 0) as Python's max
            d = (abs(r) + (0 if 0 > past else past) + (0 if 0 > before else before)
                 + 1.0 * abs(_wrap_to_pi(heading - g.heading)))
            if d != d:  # np.argmin returns the first NaN
                best = g
                break
            if best is None or d < best_d:
                best, best_d = g, d
        self.lane_index = best.index
        self.lane = best.lane
        if self.road.record_history:
            self.history.appendleft(self.create_from(self))

    # -- collisions -----------------------------------------------------------------------------
    def _is_colliding(self, other, dt):
        """RoadObject._is_colliding, with both its checks decided in Python when the answer is
        "no contact now or within dt" by more than _MARGIN, else highway-env's own code."""
        (x, y), (ox, oy) = self._xy, _pos(other)
        dx, dy = ox - x, oy - y
        r = (self.diagonal + other.diagonal) / 2 + self.speed * dt
        d2 = dx * dx + dy * dy
        if r >= 0 and d2 > (r + _MARGIN) * (r + _MARGIN):  # the spherical pre-check: far apart
            return False, False, np.zeros(2)
        if type(other) is _FastSwapDriver and self._separated(other, dt):
            return False, False, None
        return super()._is_colliding(other, dt)

    def _separated(self, other, dt) -> bool:
        """Whether utils.are_polygons_intersecting(polygons, displacements) surely returns
        (False, False, None): some edge normal of either rectangle separates them by more than
        _MARGIN even after sweeping self by its relative displacement over dt."""
        (x, y), (ox, oy) = self._xy, other._xy
        if not (abs(x) < 1e4 and abs(y) < 1e4 and abs(ox) < 1e4 and abs(oy) < 1e4):
            return False
        ca, sa = math.cos(self.heading), math.sin(self.heading)  # only an estimate: any last bit will do
        cb, sb = math.cos(other.heading), math.sin(other.heading)
        # displacement_a - displacement_b, with velocity = speed * (cos h, sin h)
        wx = (self.speed * ca - other.speed * cb) * dt
        wy = (self.speed * sa - other.speed * sb) * dt
        la, wa, lb, wb = self.LENGTH / 2, self.WIDTH / 2, other.LENGTH / 2, other.WIDTH / 2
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


def _state(car: SwapDriver) -> tuple[float, float, float, float]:
    """[px, py, vx, vy] in the library frame (y left), velocity including the slip angle."""
    steering = car.action["steering"]
    last = getattr(car, "_beta", None)  # a fast car's last step computed this very value
    beta = last[1] if last is not None and last[0] is steering else np.arctan(0.5 * np.tan(steering))
    vx = car.speed * np.cos(car.heading + beta)
    vy = car.speed * np.sin(car.heading + beta)
    # + 0.0 turns -0.0 into 0.0 (cosmetic, but it keeps printed data tidy)
    return float(car.position[0]), -float(car.position[1]) + 0.0, float(vx), -float(vy) + 0.0


def _setup(seed: int, regime: dict[str, Any], behaviour: str, minjerk: bool | None, lead_in: float,
           reference: bool) -> tuple[Road, bool]:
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
    driver_cls = SwapDriver if reference else _FastSwapDriver
    cars = []
    for lane_id, goal, x, role in ((0, 1, x_ego, roles[0]), (1, 0, x_oth, roles[1])):
        driver = sample_driver(rng)
        v = rng.uniform(*regime["v_init"])
        v0 = rng.uniform(*regime["v0"])
        cars.append(driver_cls(road, lanes[lane_id].position(x, 0.0), v, v0, goal, driver, negotiate, role,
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
        reference: step the cars with highway-env's own methods (:class:`SwapDriver`, ~5x slower)
            instead of :class:`_FastSwapDriver`; the result is the same bit for bit (for tests).

    Returns:
        ``states`` ``[2, n_record, 4]`` (ego, other; px, py, vx, vy), ``crashed``, ``ego_yields``.
    """
    road, ego_yields = _setup(seed, regime, behaviour, minjerk, lead_in, reference)
    cars = road.vehicles
    sim_dt = 1.0 / sim_hz
    sub = int(round(record_dt / sim_dt))
    if sub < 1 or abs(sub * sim_dt - record_dt) > 1e-9:
        raise ValueError(f"record_dt={record_dt} must be a whole number of simulation steps 1/{sim_hz} s")
    rows: tuple[list, list] = ([], [])
    crashed = False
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
