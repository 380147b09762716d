"""Faster code paths for highway-env's road, lanes, vehicle control and observation; same model.

Profiling ``highway-fast-v0`` (20 vehicles, 5 Hz) shows most of a step in pure-Python
bookkeeping, not in the vehicle model: ``Road.neighbour_vehicles`` loops over every vehicle
for every query (each vehicle asks several times per frame: IDM for its lane and target lane,
MOBIL for each side lane), each loop calling ``StraightLane.local_coordinates`` (two
``np.dot`` on 2-vectors), and ``RoadNetwork.get_closest_lane_index`` runs the same per-lane
arithmetic with numpy scalars for every vehicle after every frame.

:func:`speed_up` swaps, in place, the classes of a road, its network and its straight lanes
for the subclasses below, which compute the same quantities with Python floats and answer
neighbour queries during ``Road.act`` from a per-frame, per-lane sorted index (positions do
not change while vehicles decide; the index is dropped before ``Road.step`` moves them).
The vehicle mixins (:class:`FastSteeringMixin`, :class:`FastIDMMixin`, used by
``tiebreak.envs.highway``'s noisy vehicles) run lane keeping, IDM/MOBIL, the kinematic step and
the separating-axis collision test on Python floats, and :class:`FastKinematicObservation`
builds the Kinematics observation with numpy instead of pandas.

Results equal highway-env's up to floating-point rounding (tests compare whole noisy episodes to
1e-7; a 300-episode planner run takes the same decisions); anything unusual (curved lanes,
connected-lane search, road objects, other observation settings) falls back to highway-env's
own code.
"""

from __future__ import annotations

import math
import sys
from bisect import bisect_left
from functools import cache
from importlib import metadata
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

_TWO_PI = 2 * math.pi

VERIFIED = "1.12"
"""The highway-env minor version these code paths were verified against (tests compare whole
episodes to highway-env's own code); on 1.10 and 1.11 ``Road`` lacks
``neighbour_vehicles_connected_lanes`` and the first step fails."""


@cache
def supported() -> bool:
    """Whether the installed highway-env is the verified minor version; on any other, says so in
    one line on stderr (once) and the env falls back to highway-env's own code."""
    try:
        version = metadata.version("highway-env")
    except metadata.PackageNotFoundError:  # pragma: no cover - highway_env imported above
        version = "unknown"
    ok = version == VERIFIED or version.startswith(VERIFIED + ".")
    if not ok:
        print(f"warning: highway-env {version} is not the version highway_fastpaths was verified against "
              f"({VERIFIED}.x): using highway-env's own code (slower)", file=sys.stderr)
    return ok


def wrap_to_pi(x: float) -> float:
    """``utils.wrap_to_pi`` on Python floats."""
    return ((x + math.pi) % _TWO_PI) - math.pi


class FastStraightLane(StraightLane):
    """A :class:`StraightLane` whose per-position queries use Python floats."""

    def _init_fast(self) -> None:
        self._f = (float(self.start[0]), float(self.start[1]), float(self.direction[0]),
                   float(self.direction[1]), float(self.direction_lateral[0]),
                   float(self.direction_lateral[1]), float(self.length), float(self.heading))

    def local_coordinates(self, position: Any) -> tuple[float, float]:
        sx, sy, dx, dy, lx, ly, _, _ = self._f
        x, y = position.tolist() if hasattr(position, "tolist") else position
        px, py = x - sx, y - sy
        return px * dx + py * dy, px * lx + py * ly

    def on_lane(self, position: Any, longitudinal: float | None = None,
                lateral: float | None = None, margin: float = 0) -> bool:
        if longitudinal is None or lateral is None:
            longitudinal, lateral = self.local_coordinates(position)
        return (abs(lateral) <= self.width / 2 + margin
                and -self.VEHICLE_LENGTH <= longitudinal < self._f[6] + self.VEHICLE_LENGTH)

    def distance_with_heading(self, position: Any, heading: float | None,
                              heading_weight: float = 1.0) -> float:
        s, r = self.local_coordinates(position)
        length = self._f[6]
        d = abs(r) + max(s - length, 0) + max(0 - s, 0)
        if heading is None:
            return d
        return d + heading_weight * abs(wrap_to_pi(heading - self._f[7]))


class FastRoadNetwork(RoadNetwork):
    """Closest-lane search without numpy scalars (first minimum on ties, as ``np.argmin``)."""

    def get_closest_lane_index(self, position: Any, heading: float | None = None):
        best, best_d = None, math.inf
        for _from, to_dict in self.graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    d = lane.distance_with_heading(position, heading)
                    if d < best_d or best is None:
                        best, best_d = (_from, _to, _id), d
        return best


class FastRoad(Road):
    """Answers ``neighbour_vehicles`` during ``act`` from a per-frame sorted index per lane, and
    skips the collision test of vehicle pairs that are far apart (highway-env's own spherical
    pre-check, done on floats before calling ``handle_collisions``)."""

    _frame: dict | None = None

    def act(self) -> None:
        self._frame = {} if not (self.objects or self.neighbour_vehicles_connected_lanes) \
            else None
        try:
            super().act()
        finally:
            self._frame = None

    def step(self, dt: float) -> None:
        if self.objects:
            return super().step(dt)
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        pos = [v.position.tolist() for v in vehicles]
        for i, vehicle in enumerate(vehicles):
            xi, yi = pos[i]
            reach = vehicle.diagonal / 2 + vehicle.speed * dt + 1e-6  # margin: never skip a
            for j in range(i + 1, len(vehicles)):                    # pair highway-env checks
                other = vehicles[j]
                xj, yj = pos[j]
                if math.hypot(xj - xi, yj - yi) > reach + other.diagonal / 2:
                    continue
                vehicle.handle_collisions(other, dt)

    def _lane_index(self, lane_index: Any) -> tuple[list[float], list[Any], Any]:
        entry = self._frame.get(lane_index)
        if entry is None:
            lane = self.network.get_lane(lane_index)
            rows = []
            for i, v in enumerate(self.vehicles):
                s_v, lat_v = lane.local_coordinates(v.position)
                if lane.on_lane(v.position, s_v, lat_v, margin=1):
                    rows.append((s_v, i, v))
            rows.sort(key=lambda r: (r[0], r[1]))
            entry = ([r[0] for r in rows], [r[2] for r in rows], lane)
            self._frame[lane_index] = entry
        return entry

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None):
        if self._frame is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        svals, vs, lane = self._lane_index(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        k = bisect_left(svals, s)
        n = len(svals)
        # front: smallest s_v >= s (the last such vehicle in road order on exact ties)
        j = k
        while j < n and vs[j] is vehicle:
            j += 1
        front = None
        if j < n:
            m = j
            while m + 1 < n and svals[m + 1] == svals[j]:
                m += 1
            front = next(vs[i] for i in range(m, j - 1, -1) if vs[i] is not vehicle)
        # rear: largest s_v < s (the first such vehicle in road order on exact ties)
        rear = None
        if k > 0:
            i = k - 1
            while i > 0 and svals[i - 1] == svals[k - 1]:
                i -= 1
            rear = vs[i]
        return front, rear


def speed_up(road: Road) -> Road:
    """Swap ``road``'s classes for the fast ones, in place (straight lanes only); returns it."""
    lanes = [lane for to_dict in road.network.graph.values() for ls in to_dict.values()
             for lane in ls]
    if type(road) is not Road or type(road.network) is not RoadNetwork:
        return road  # a custom road or network: leave it alone
    if not all(type(lane) in (StraightLane, FastStraightLane) for lane in lanes):
        return road
    for lane in lanes:
        lane.__class__ = FastStraightLane
        lane._init_fast()
    road.network.__class__ = FastRoadNetwork
    road.__class__ = FastRoad
    return road


# ----------------------------------------------------------------------------- vehicle control


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _polygon(v: Any) -> list[tuple[float, float]]:
    """``RoadObject.polygon``: the 4 corners (and the first again) of the vehicle's rectangle."""
    c, s = math.cos(v.heading), math.sin(v.heading)
    x, y = v.position.tolist()
    hl, hw = v.LENGTH / 2, v.WIDTH / 2
    pts = [(c * px - s * py + x, s * px + c * py + y)
           for px, py in ((-hl, -hw), (-hl, hw), (hl, hw), (hl, -hw))]
    return [*pts, pts[0]]


def _velocity(v: Any, dt: float) -> tuple[float, float]:
    return v.speed * math.cos(v.heading) * dt, v.speed * math.sin(v.heading) * dt


def _interval_distance(min_a: float, max_a: float, min_b: float, max_b: float) -> float:
    return min_b - max_a if min_a < min_b else min_a - max_b


def _sat(a: list, b: list, da: tuple[float, float], db: tuple[float, float]):
    """``utils.are_polygons_intersecting`` on Python floats: (intersecting, will intersect,
    translation)."""
    intersecting = will_intersect = True
    min_distance, axis = math.inf, None
    rx, ry = da[0] - db[0], da[1] - db[1]
    for polygon in (a, b):
        for (x1, y1), (x2, y2) in zip(polygon, polygon[1:], strict=False):
            nx, ny = -y2 + y1, x2 - x1
            norm = math.sqrt(nx * nx + ny * ny)
            nx, ny = nx / norm, ny / norm
            pa = [px * nx + py * ny for px, py in a]
            pb = [px * nx + py * ny for px, py in b]
            min_a, max_a, min_b, max_b = min(pa), max(pa), min(pb), max(pb)
            if _interval_distance(min_a, max_a, min_b, max_b) > 0:
                intersecting = False
            vp = nx * rx + ny * ry
            if vp < 0:
                min_a += vp
            else:
                max_a += vp
            distance = _interval_distance(min_a, max_a, min_b, max_b)
            if distance > 0:
                will_intersect = False
            if not intersecting and not will_intersect:
                break
            if abs(distance) < min_distance:
                min_distance = abs(distance)
                cx = sum(p[0] for p in a[:-1]) / 4 - sum(p[0] for p in b[:-1]) / 4
                cy = sum(p[1] for p in a[:-1]) / 4 - sum(p[1] for p in b[:-1]) / 4
                axis = (nx, ny) if cx * nx + cy * ny > 0 else (-nx, -ny)
    translation = np.array([min_distance * axis[0], min_distance * axis[1]]) \
        if will_intersect else None
    return intersecting, will_intersect, translation


class FastSteeringMixin:
    """Lane-keeping control of highway-env's ``ControlledVehicle`` on Python floats (numpy's
    scalar calls, ``np.clip`` on one number, cost more than the arithmetic they wrap, and run
    for every vehicle at every frame). Active on a :class:`FastRoad`; on any other road
    highway-env's methods run unchanged."""

    def steering_control(self, target_lane_index: Any) -> float:
        if not isinstance(self.road, FastRoad):
            return super().steering_control(target_lane_index)
        target_lane = self.road.network.get_lane(target_lane_index)
        lon, lat = target_lane.local_coordinates(self.position)
        lane_future_heading = target_lane.heading_at(lon + self.speed * self.TAU_PURSUIT)
        speed = utils.not_zero(self.speed)
        heading_command = math.asin(_clip(-self.KP_LATERAL * lat / speed, -1, 1))
        heading_ref = lane_future_heading + _clip(heading_command, -math.pi / 4, math.pi / 4)
        heading_rate_command = self.KP_HEADING * wrap_to_pi(heading_ref - self.heading)
        slip_angle = math.asin(_clip(self.LENGTH / 2 / speed * heading_rate_command, -1, 1))
        steering = math.atan(2 * math.tan(slip_angle))
        return float(_clip(steering, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))

    def _is_colliding(self, other: Any, dt: float):
        """``RoadObject._is_colliding`` (spherical pre-check, then highway-env's separating-axis
        test on the two rectangles and their displacements) on Python floats."""
        if not isinstance(self.road, FastRoad) or not isinstance(other, FastSteeringMixin):
            return super()._is_colliding(other, dt)
        x, y = self.position.tolist()
        ox, oy = other.position.tolist()
        if math.hypot(ox - x, oy - y) > (self.diagonal + other.diagonal) / 2 + self.speed * dt:
            return False, False, np.zeros(2)
        return _sat(_polygon(self), _polygon(other), _velocity(self, dt), _velocity(other, dt))

    def _kinematic_step(self, dt: float) -> None:
        """``Vehicle.step`` (kinematic bicycle model) on Python floats, same operation order."""
        self.clip_actions()
        beta = math.atan(1 / 2 * math.tan(self.action["steering"]))
        speed, heading = self.speed, self.heading
        pos = self.position
        pos[0] += speed * math.cos(heading + beta) * dt
        pos[1] += speed * math.sin(heading + beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading = heading + speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed = speed + self.action["acceleration"] * dt
        self.on_state_update()


class FastIDMMixin(FastSteeringMixin):
    """IDM (Treiber et al. 2000) and MOBIL (Kesting et al. 2007) of highway-env's
    ``IDMVehicle`` on Python floats; same equations, same fallback as the steering mixin."""

    def acceleration(self, ego_vehicle: Any, front_vehicle: Any = None,
                     rear_vehicle: Any = None) -> float:
        if not isinstance(self.road, FastRoad):
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        target = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            target = _clip(target, 0, ego_vehicle.lane.speed_limit)
        acc = self.COMFORT_ACC_MAX * (
            1 - (max(ego_vehicle.speed, 0) / abs(utils.not_zero(target))) ** self.DELTA)
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acc -= self.COMFORT_ACC_MAX * (
                self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d)) ** 2
        return acc

    def desired_gap(self, ego_vehicle: Any, front_vehicle: Any = None,
                    projected: bool = True) -> float:
        if not isinstance(self.road, FastRoad):
            return super().desired_gap(ego_vehicle, front_vehicle, projected)
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        if projected:
            he, hf = ego_vehicle.heading, front_vehicle.heading
            ce, se = math.cos(he), math.sin(he)
            dv = ((ego_vehicle.speed * ce - front_vehicle.speed * math.cos(hf)) * ce
                  + (ego_vehicle.speed * se - front_vehicle.speed * math.sin(hf)) * se)
        else:
            dv = ego_vehicle.speed - front_vehicle.speed
        return (self.DISTANCE_WANTED + ego_vehicle.speed * self.TIME_WANTED
                + ego_vehicle.speed * dv / (2 * math.sqrt(ab)))

    def _idm_act(self) -> None:
        """``IDMVehicle.act`` (MOBIL lane changes, IDM acceleration) without numpy scalars."""
        if self.crashed:
            return
        action = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = _clip(self.steering_control(self.target_lane_index),
                                   -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        front, rear = self.road.neighbour_vehicles(self, self.lane_index)
        acc = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
        if self.lane_index != self.target_lane_index:
            front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
            acc = min(acc, self.acceleration(ego_vehicle=self, front_vehicle=front,
                                             rear_vehicle=rear))
        action["acceleration"] = _clip(acc, -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, action)


# ----------------------------------------------------------------------------- observation

_KINEMATIC = ("presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h")


class FastKinematicObservation(KinematicObservation):
    """highway-env's ``Kinematics`` observation built with numpy instead of pandas data frames
    (which took half of an env step). Same rows, normalisation, clipping and padding; feature
    sets or orders it does not cover run highway-env's own ``observe``."""

    def observe(self) -> np.ndarray:
        if (not self.env.road or self.order != "sorted"
                or any(f not in _KINEMATIC for f in self.features)):
            return super().observe()
        return self.observe64().astype(self.space().dtype)

    def observe64(self) -> np.ndarray:
        """``observe`` before its cast to float32 (a road and the features it covers)."""
        ego = self.observer_vehicle
        close = self.env.road.close_objects_to(
            ego, self.env.PERCEPTION_DISTANCE, count=self.vehicles_count - 1,
            see_behind=self.see_behind, sort=True, vehicles_only=not self.include_obstacles)
        rows = [ego, *close[-self.vehicles_count + 1:]] if close else [ego]
        pos = np.array([v.position for v in rows], float)
        heading = np.array([float(getattr(v, "heading", 0.0)) for v in rows])
        speed = np.array([float(getattr(v, "speed", 0.0)) for v in rows])
        cols = {"presence": np.ones(len(rows)), "x": pos[:, 0], "y": pos[:, 1],
                "vx": speed * np.cos(heading), "vy": speed * np.sin(heading),
                "heading": heading, "cos_h": np.cos(heading), "sin_h": np.sin(heading)}
        if not self.absolute and len(rows) > 1:
            for k in ("x", "y", "vx", "vy"):
                cols[k][1:] -= cols[k][0]
        if self.normalize:
            if not self.features_range:
                self.normalize_obs(_EmptyFrame())  # fills the default ranges
            for f, (lo, hi) in self.features_range.items():
                if f in cols:
                    cols[f] = -1 + (cols[f] - lo) * 2 / (hi - lo)
                    if self.clip:
                        cols[f] = np.clip(cols[f], -1, 1)
        obs = np.zeros((self.vehicles_count, len(self.features)))
        obs[: len(rows)] = np.stack([cols[f] for f in self.features], axis=1)
        return obs


class _EmptyFrame(dict):
    """Stands in for the data frame so ``normalize_obs`` only sets ``features_range``."""
