"""The planner's lookahead copies of the noisy highway, simulated together in one numba kernel.

The lookahead planner (:mod:`tiebreak.learners.planner`) scores each first action by simulating
a copy of the env for a few decisions; on highway-env's Python vehicle models that is most of a
decision's cost. :func:`simulate` runs the same model, highway-env 1.12's
``highway-fast-v0`` with tiebreak's control noise, for all copies of a decision in one compiled
call:

* IDM acceleration (Treiber et al. 2000) and MOBIL lane changes (Kesting et al. 2007) of
  ``IDMVehicle``, the meta-action control of ``MDPVehicle`` (target speeds, lane changes,
  the cascaded lane-keeping steering), the kinematic bicycle step, and the separating-axis
  collision test of the ego vehicle against every other (``HighwayEnvFast`` checks no other
  pair), with the impact displacement applied at the next step;
* the noise of :func:`tiebreak.envs.highway._add_noise`, consumed in the simulator's order
  (the ego vehicle's meta-action update, then every vehicle of the road each frame; crashed
  vehicles draw nothing) from a block of standard normals that each copy draws from its own
  seeded generator, the stream the per-copy code draws two at a time;
* after each decision, the raw true-reward terms and the features φ of
  :func:`tiebreak.envs.highway.features`, and highway-env's default ``Kinematics`` observation
  (:data:`KIN_FEATURES` of the ego and its :data:`KIN_VEHICLES` - 1 nearest vehicles), so any
  reward of them (true, linear, network) is computed vectorised over copies.

:func:`extract` reads the state of a live env into arrays and returns ``None`` for anything the
kernel does not model (curved or several road segments, road objects, other vehicle classes,
routes, a lane end within reach, other actions); the planner then simulates deep copies as
before. Tests compare lookahead returns and whole planner episodes with the per-copy code
(highway-env's own classes with :mod:`tiebreak.envs.highway_fastpaths`), to 1e-9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

_TWO_PI = 2 * math.pi

# per-vehicle float state (columns of ``State.x``)
X, Y, H, V, TS, TIMER, IX, IY = range(8)
# per-vehicle int state (columns of ``State.i``)
LANE, TLANE, CRASHED, HASIMP, IDM, CHECK, LC = range(7)
# per-vehicle parameters (columns of ``State.p``)
(P_LEN, P_WID, P_DIAG, P_MAXSTEER, P_KPA, P_KPH, P_KPL, P_TAUP, P_VMAX, P_VMIN, P_ACCMAX,
 P_CMAX, P_CMIN, P_D0, P_TAU, P_DELTA, P_POLITE, P_GAIN, P_BRAKE, P_DELAY) = range(20)
N_PARAMS = 20
# lane columns
L_SX, L_SY, L_DX, L_DY, L_LX, L_LY, L_LEN, L_HEAD, L_WID, L_VLIM, L_FORBID = range(11)
N_LANE = 11
# raw observables per decision (columns of ``simulate``'s output)
RAW_NAMES: tuple[str, ...] = (
    *(f"gap_{side}_lane{i}" for i in range(3) for side in ("front", "rear")),  # [m]
    "gap_ahead",  # [m] in the ego's lane
    "forward_speed", "speed",  # [m/s]
    "heading_error",  # [rad] relative to the ego's lane
    "crashed",
)
R_GAPS, R_AHEAD, R_VFWD, R_SPEED, R_HEADING, R_CRASHED = 0, 6, 7, 8, 9, 10
KIN_VEHICLES = 5  # rows of highway-env's default Kinematics observation: the ego, 4 others
KIN_FEATURES: tuple[str, ...] = ("presence", "x", "y", "vx", "vy")  # its default columns
RAW_NAMES += tuple(f"kin{v}_{f}" for v in range(KIN_VEHICLES) for f in KIN_FEATURES)
"""... then the ``Kinematics`` observation row by row, normalised to [-1, 1] and clipped as
highway-env does (the ego's row absolute, the others relative to it; rows of absent vehicles 0)."""
R_KIN = R_CRASHED + 1
N_RAW = len(RAW_NAMES)
VEHICLE_LENGTH = 5.0  # highway-env's AbstractLane.VEHICLE_LENGTH [m]


@dataclass(frozen=True)
class State:
    """A road's state as arrays (one road segment of parallel straight lanes)."""

    x: np.ndarray
    """``[N, 8]`` floats per vehicle: x, y [m], heading [rad], speed, target speed [m/s],
    MOBIL timer [s], pending impact x, y [m]."""
    i: np.ndarray
    """``[N, 7]`` ints per vehicle: lane, target lane, crashed, has impact, is IDM, checks
    collisions, changes lanes."""
    p: np.ndarray
    """``[N, 20]`` per-vehicle model constants (size, controller gains, IDM/MOBIL parameters)."""
    lanes: np.ndarray
    """``[L, 11]`` per lane: start, direction, lateral direction, length, heading, width, speed
    limit (NaN: none), forbidden."""
    ego: int
    """Index of the ego vehicle."""
    target_speeds: np.ndarray
    """The ego's meta-action target speeds [m/s] (uniform, at least two)."""
    noise: tuple[float, float]
    """Control noise stds: acceleration [m/s²], steering [rad]."""
    dt: float
    """Simulation step [s]."""
    frames: int
    """Simulation steps per decision."""
    time: float
    """Env time [s] at this state."""
    observation: tuple[float, float, float, float]
    """The ``Kinematics`` observation's perception distance [m] and the half-widths of its
    normalisation ranges: x, y [m], vx and vy [m/s]."""


def extract(env: Any, prune: tuple[float, float], depth: int) -> State | None:
    """The arrays :func:`simulate` needs, for the vehicles a planner copy keeps (``prune``: the
    longitudinal window [m] around the ego), or ``None`` where the kernel does not model the
    env exactly (the planner then copies the env)."""
    from highway_env.envs.common.action import DiscreteMetaAction

    from tiebreak.envs.highway_fastpaths import FastRoad, FastStraightLane

    base = getattr(env, "unwrapped", env)
    road = getattr(base, "road", None)
    if not isinstance(getattr(base, "config", None), dict) or _model(base) != "env" \
            or type(road) is not FastRoad or road.objects \
            or getattr(road, "neighbour_vehicles_connected_lanes", False):
        return None
    cfg = base.config
    frames = int(cfg["simulation_frequency"] // cfg["policy_frequency"])
    at = type(base.action_type)
    if at is not DiscreteMetaAction or base.action_type.actions != DiscreteMetaAction.ACTIONS_ALL \
            or cfg.get("manual_control") or frames < 1 or base.steps % frames != 0 \
            or len(base.controlled_vehicles) != 1:
        return None
    graph = road.network.graph
    segments = [(a, b) for a, to in graph.items() for b in to]
    if len(segments) != 1:
        return None
    lanes = graph[segments[0][0]][segments[0][1]]
    if not all(type(lane) is FastStraightLane for lane in lanes):
        return None
    ego_v = base.vehicle
    x0 = float(ego_v.position[0])
    kept = [v for v in road.vehicles if v is ego_v or prune[0] <= v.position[0] - x0 <= prune[1]]
    dt = 1.0 / float(cfg["simulation_frequency"])
    reach = (depth + 1) * frames * dt * 40.0 + 10.0  # [m] farthest a vehicle can travel
    L = np.zeros((len(lanes), N_LANE))
    for k, lane in enumerate(lanes):
        sx, sy, dx, dy, lx, ly, length, heading = lane._f
        vlim = np.nan if lane.speed_limit is None else float(lane.speed_limit)
        L[k] = (sx, sy, dx, dy, lx, ly, length, heading, float(lane.width), vlim,
                float(bool(lane.forbidden)))
    n = len(kept)
    xs, ints, ps = np.zeros((n, 8)), np.zeros((n, 7), np.int64), np.zeros((n, N_PARAMS))
    ego = -1
    for k, v in enumerate(kept):
        if v is ego_v:
            if _model(v) != "mdp":
                return None
            ego = k
        elif _model(v) != "idm" or v.route:
            return None
        li, ti = v.lane_index, v.target_lane_index
        if li[:2] != segments[0] or ti[:2] != segments[0]:
            return None
        s = lanes[li[2]].local_coordinates(v.position)[0]
        if s + reach > lanes[li[2]].length - VEHICLE_LENGTH / 2:
            return None  # follow_road (the next road segment) could matter in the lookahead
        imp = v.impact
        xs[k] = (v.position[0], v.position[1], v.heading, v.speed, v.target_speed,
                 float(getattr(v, "timer", 0.0)), 0.0 if imp is None else imp[0],
                 0.0 if imp is None else imp[1])
        idm = v is not ego_v
        ints[k] = (li[2], ti[2], int(v.crashed), int(imp is not None), int(idm),
                   int(v.check_collisions and v.collidable and v.solid),
                   int(idm and v.enable_lane_change))
        if not (v.collidable and v.solid):
            return None
        ps[k, :P_ACCMAX] = (v.LENGTH, v.WIDTH, v.diagonal, v.MAX_STEERING_ANGLE, v.KP_A,
                            v.KP_HEADING, v.KP_LATERAL, v.TAU_PURSUIT, v.MAX_SPEED, v.MIN_SPEED)
        if idm:
            ps[k, P_ACCMAX:] = (v.ACC_MAX, v.COMFORT_ACC_MAX, v.COMFORT_ACC_MIN,
                                v.DISTANCE_WANTED, v.TIME_WANTED, v.DELTA, v.POLITENESS,
                                v.LANE_CHANGE_MIN_ACC_GAIN, v.LANE_CHANGE_MAX_BRAKING_IMPOSED,
                                v.LANE_CHANGE_DELAY)
    ts = np.asarray(ego_v.target_speeds, float)
    if ts.size < 2 or not np.allclose(np.diff(ts), ts[1] - ts[0]):
        return None
    return State(xs, ints, ps, L, ego, ts, tuple(float(s) for s in road.noise_std), dt, frames,
                 float(base.time), _observation_ranges(base, len(lanes)))


def _observation_ranges(base: Any, n_lanes: int) -> tuple[float, float, float, float]:
    """What ``KinematicObservation.normalize_obs`` takes as its default ranges on a road of
    ``n_lanes`` lanes (x: 5, vx and vy: 2 times the vehicle class's top speed; y: the default
    lane width times the lanes), beside the env's perception distance."""
    from highway_env.road.lane import AbstractLane
    from highway_env.vehicle.kinematics import Vehicle

    return (float(base.PERCEPTION_DISTANCE), 5.0 * Vehicle.MAX_SPEED,
            AbstractLane.DEFAULT_WIDTH * n_lanes, 2.0 * Vehicle.MAX_SPEED)


def _model(obj: Any) -> str | None:
    """What the kernel models ``obj`` as: the ``BATCHSIM_MODEL`` its own class declares
    (``env``, ``mdp``, ``idm``: :mod:`tiebreak.envs.highway`'s noisy env and vehicles); a
    subclass that does not declare it again may behave otherwise and is not modelled."""
    return type(obj).__dict__.get("BATCHSIM_MODEL")


def draws_per_copy(state: State, decisions: int) -> int:
    """Most standard normals one copy consumes in ``decisions`` decisions."""
    if state.noise == (0.0, 0.0):
        return 0
    return 2 * decisions * (state.frames * len(state.x) + 1)


def simulate(state: State, first: np.ndarray, continuation: int, decisions: int,
             noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one copy of ``state`` per first action for ``decisions`` decisions (the first
    action, then ``continuation``), each until the ego vehicle crashes.

    ``noise``: ``[B, draws_per_copy]`` standard normals per copy. Returns ``raw``
    ``[B, D, N_RAW]`` (the ego's observables after each decision, :data:`RAW_NAMES`; rows after
    a crash are 0) and ``done`` ``[B]`` (decisions simulated: ``D``, or the decision at which
    the ego crashed, counted).
    """
    first = np.asarray(first, np.int64)
    B = len(first)
    raw = np.zeros((B, decisions, N_RAW))
    done = np.zeros(B, np.int64)
    noise = np.ascontiguousarray(noise, float).reshape(B, -1)
    if noise.shape[1] < draws_per_copy(state, decisions):
        raise ValueError(f"need {draws_per_copy(state, decisions)} normals per copy, "
                         f"got {noise.shape[1]}")
    _simulate(state.x, state.i, state.p, state.lanes, state.ego, state.target_speeds,
              state.noise[0], state.noise[1], state.dt, state.frames, first, int(continuation),
              decisions, noise, np.asarray(state.observation, float), raw, done)
    return raw, done


# ----------------------------------------------------------------------------- kernel
# Each function mirrors the highway-env (1.12) method named in its docstring, operation for
# operation, so results agree to rounding.

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@_jit
def _not_zero(x):
    """``utils.not_zero`` (eps 1e-2)."""
    if abs(x) > 1e-2:
        return x
    return 1e-2 if x >= 0 else -1e-2


@_jit
def _wrap(x):
    """``utils.wrap_to_pi``."""
    return ((x + math.pi) % _TWO_PI) - math.pi


@_jit
def _local(L, k, x, y):
    """``StraightLane.local_coordinates``."""
    px, py = x - L[k, L_SX], y - L[k, L_SY]
    return px * L[k, L_DX] + py * L[k, L_DY], px * L[k, L_LX] + py * L[k, L_LY]


@_jit
def _closest_lane(L, x, y, h):
    """``RoadNetwork.get_closest_lane_index`` (first minimum of ``distance_with_heading``)."""
    best, best_d = -1, np.inf
    for k in range(L.shape[0]):
        s, r = _local(L, k, x, y)
        d = abs(r) + max(s - L[k, L_LEN], 0.0) + max(0.0 - s, 0.0)
        d = d + 1.0 * abs(_wrap(h - L[k, L_HEAD]))
        if d < best_d or best < 0:
            best, best_d = k, d
    return best


@_jit
def _reachable(L, k, x, y):
    """``StraightLane.is_reachable_from``."""
    if L[k, L_FORBID] != 0.0:
        return False
    s, r = _local(L, k, x, y)
    return abs(r) <= 2 * L[k, L_WID] and 0 <= s < L[k, L_LEN] + VEHICLE_LENGTH


@_jit
def _neighbours(xs, L, me, lane):
    """``Road.neighbour_vehicles(me, lane)``: (front, rear) indices, -1 for none."""
    s = _local(L, lane, xs[me, X], xs[me, Y])[0]
    front, rear = -1, -1
    s_front, s_rear = 0.0, 0.0
    for v in range(xs.shape[0]):
        if v == me:
            continue
        s_v, lat_v = _local(L, lane, xs[v, X], xs[v, Y])
        if not (abs(lat_v) <= L[lane, L_WID] / 2 + 1
                and -VEHICLE_LENGTH <= s_v < L[lane, L_LEN] + VEHICLE_LENGTH):
            continue
        if s <= s_v and (front < 0 or s_v <= s_front):
            s_front, front = s_v, v
        if s_v < s and (rear < 0 or s_v > s_rear):
            s_rear, rear = s_v, v
    return front, rear


@_jit
def _lane_distance(xs, ii, L, a, b):
    """``RoadObject.lane_distance_to`` (a to b along a's lane)."""
    lane = ii[a, LANE]
    return _local(L, lane, xs[b, X], xs[b, Y])[0] - _local(L, lane, xs[a, X], xs[a, Y])[0]


@_jit
def _desired_gap(xs, P, k, e, f):
    """``IDMVehicle.desired_gap`` of vehicle k's parameters, projected (highway_fastpaths's order)."""
    ab = -P[k, P_CMAX] * P[k, P_CMIN]
    he, hf = xs[e, H], xs[f, H]
    ce, se = math.cos(he), math.sin(he)
    dv = ((xs[e, V] * ce - xs[f, V] * math.cos(hf)) * ce
          + (xs[e, V] * se - xs[f, V] * math.sin(hf)) * se)
    return P[k, P_D0] + xs[e, V] * P[k, P_TAU] + xs[e, V] * dv / (2 * math.sqrt(ab))


@_jit
def _acceleration(xs, ii, P, L, k, e, f):
    """``IDMVehicle.acceleration`` with vehicle k's parameters for ego e behind front f."""
    if e < 0:
        return 0.0
    target = xs[e, TS]
    vlim = L[ii[e, LANE], L_VLIM]
    if not math.isnan(vlim):
        target = _clip(target, 0.0, vlim)
    acc = P[k, P_CMAX] * (1 - (max(xs[e, V], 0.0) / abs(_not_zero(target))) ** P[k, P_DELTA])
    if f >= 0:
        d = _lane_distance(xs, ii, L, e, f)
        acc -= P[k, P_CMAX] * (_desired_gap(xs, P, k, e, f) / _not_zero(d)) ** 2
    return acc


@_jit
def _steering(xs, P, L, k, lane):
    """``ControlledVehicle.steering_control`` (highway_fastpaths's ``FastSteeringMixin`` order)."""
    lon, lat = _local(L, lane, xs[k, X], xs[k, Y])
    future_heading = L[lane, L_HEAD]  # straight lane: heading_at is constant
    speed = _not_zero(xs[k, V])
    heading_command = math.asin(_clip(-P[k, P_KPL] * lat / speed, -1.0, 1.0))
    heading_ref = future_heading + _clip(heading_command, -math.pi / 4, math.pi / 4)
    heading_rate = P[k, P_KPH] * _wrap(heading_ref - xs[k, H])
    slip = math.asin(_clip(P[k, P_LEN] / 2 / speed * heading_rate, -1.0, 1.0))
    steering = math.atan(2 * math.tan(slip))
    return _clip(steering, -P[k, P_MAXSTEER], P[k, P_MAXSTEER])


@_jit
def _mobil(xs, ii, P, L, k, lane):
    """``IDMVehicle.mobil`` (no route)."""
    new_front, new_rear = _neighbours(xs, L, k, lane)
    new_rear_a = _acceleration(xs, ii, P, L, k, new_rear, new_front)
    new_rear_pred_a = _acceleration(xs, ii, P, L, k, new_rear, k)
    if new_rear_pred_a < -P[k, P_BRAKE]:
        return False
    old_front, old_rear = _neighbours(xs, L, k, ii[k, LANE])
    self_pred_a = _acceleration(xs, ii, P, L, k, k, new_front)
    self_a = _acceleration(xs, ii, P, L, k, k, old_front)
    old_rear_a = _acceleration(xs, ii, P, L, k, old_rear, k)
    old_rear_pred_a = _acceleration(xs, ii, P, L, k, old_rear, old_front)
    jerk = self_pred_a - self_a + P[k, P_POLITE] * (
        new_rear_pred_a - new_rear_a + old_rear_pred_a - old_rear_a)
    return not jerk < P[k, P_GAIN]


@_jit
def _change_lane_policy(xs, ii, P, L, k):
    """``IDMVehicle.change_lane_policy`` (one road segment)."""
    if ii[k, LANE] != ii[k, TLANE]:
        for v in range(xs.shape[0]):
            if v != k and ii[v, LANE] != ii[k, TLANE] and ii[v, TLANE] == ii[k, TLANE]:
                d = _lane_distance(xs, ii, L, k, v)
                d_star = _desired_gap(xs, P, k, k, v)
                if 0 < d < d_star:
                    ii[k, TLANE] = ii[k, LANE]
                    break
        return
    if not P[k, P_DELAY] < xs[k, TIMER]:
        return
    xs[k, TIMER] = 0.0
    lane = ii[k, LANE]
    for cand in (lane - 1, lane + 1):
        if cand < 0 or cand >= L.shape[0]:
            continue
        if not _reachable(L, cand, xs[k, X], xs[k, Y]):
            continue
        if abs(xs[k, V]) < 1:
            continue
        if _mobil(xs, ii, P, L, k, cand):
            ii[k, TLANE] = cand


@_jit
def _noise(xs, ii, P, act, k, a_std, s_std, noise, ptr):
    """``_add_noise``: two draws unless crashed or noiseless; returns the new pointer."""
    if ii[k, CRASHED] != 0 or (a_std == 0.0 and s_std == 0.0):
        return ptr
    da, ds = noise[ptr], noise[ptr + 1]
    act[k, 1] = act[k, 1] + a_std * da
    steering = act[k, 0] + s_std * ds
    act[k, 0] = min(max(steering, -P[k, P_MAXSTEER]), P[k, P_MAXSTEER])
    return ptr + 2


@_jit
def _ego_act(xs, ii, P, L, act, k, meta, ts):
    """``MDPVehicle.act`` / ``ControlledVehicle.act`` with meta-action ``meta`` (-1: none)."""
    if meta == 3 or meta == 4:  # FASTER, SLOWER: from the current speed's index
        n = ts.shape[0]
        x = (xs[k, V] - ts[0]) / (ts[n - 1] - ts[0])
        idx = int(_clip(np.rint(x * (n - 1)), 0, n - 1)) + (1 if meta == 3 else -1)
        idx = int(_clip(idx, 0, n - 1))
        xs[k, TS] = ts[idx]
    elif meta == 0 or meta == 2:  # LANE_LEFT, LANE_RIGHT
        target = int(_clip(ii[k, TLANE] + (1 if meta == 2 else -1), 0, L.shape[0] - 1))
        if _reachable(L, target, xs[k, X], xs[k, Y]):
            ii[k, TLANE] = target
    act[k, 0] = _clip(_steering(xs, P, L, k, ii[k, TLANE]), -P[k, P_MAXSTEER], P[k, P_MAXSTEER])
    act[k, 1] = P[k, P_KPA] * (xs[k, TS] - xs[k, V])


@_jit
def _idm_act(xs, ii, P, L, act, k):
    """``IDMVehicle.act`` (highway_fastpaths's ``_idm_act``); a crashed vehicle keeps its action."""
    if ii[k, CRASHED] != 0:
        return
    if ii[k, LC] != 0:
        _change_lane_policy(xs, ii, P, L, k)
    act[k, 0] = _clip(_steering(xs, P, L, k, ii[k, TLANE]), -P[k, P_MAXSTEER], P[k, P_MAXSTEER])
    front, _ = _neighbours(xs, L, k, ii[k, LANE])
    acc = _acceleration(xs, ii, P, L, k, k, front)
    if ii[k, LANE] != ii[k, TLANE]:
        front, _ = _neighbours(xs, L, k, ii[k, TLANE])
        acc = min(acc, _acceleration(xs, ii, P, L, k, k, front))
    act[k, 1] = _clip(acc, -P[k, P_ACCMAX], P[k, P_ACCMAX])


@_jit
def _step(xs, ii, P, L, act, k, dt):
    """``Vehicle.step`` (``clip_actions``, kinematic bicycle, impact, ``on_state_update``)."""
    if ii[k, IDM] != 0:
        xs[k, TIMER] += dt
    if ii[k, CRASHED] != 0:
        act[k, 0] = 0.0
        act[k, 1] = -1.0 * xs[k, V]
    if xs[k, V] > P[k, P_VMAX]:
        act[k, 1] = min(act[k, 1], 1.0 * (P[k, P_VMAX] - xs[k, V]))
    elif xs[k, V] < P[k, P_VMIN]:
        act[k, 1] = max(act[k, 1], 1.0 * (P[k, P_VMIN] - xs[k, V]))
    beta = math.atan(1 / 2 * math.tan(act[k, 0]))
    speed, heading = xs[k, V], xs[k, H]
    xs[k, X] += speed * math.cos(heading + beta) * dt
    xs[k, Y] += speed * math.sin(heading + beta) * dt
    if ii[k, HASIMP] != 0:
        xs[k, X] += xs[k, IX]
        xs[k, Y] += xs[k, IY]
        ii[k, CRASHED] = 1
        ii[k, HASIMP] = 0
    xs[k, H] = heading + speed * math.sin(beta) / (P[k, P_LEN] / 2) * dt
    xs[k, V] = speed + act[k, 1] * dt
    ii[k, LANE] = _closest_lane(L, xs[k, X], xs[k, Y], xs[k, H])


@_jit
def _polygon(xs, P, k, out):
    """``RoadObject.polygon`` (highway_fastpaths's ``_polygon``) into ``out`` ``[5, 2]``."""
    c, s = math.cos(xs[k, H]), math.sin(xs[k, H])
    x, y = xs[k, X], xs[k, Y]
    hl, hw = P[k, P_LEN] / 2, P[k, P_WID] / 2
    for m in range(4):
        px = -hl if m < 2 else hl
        py = -hw if m == 0 or m == 3 else hw
        out[m, 0] = c * px - s * py + x
        out[m, 1] = s * px + c * py + y
    out[4, 0], out[4, 1] = out[0, 0], out[0, 1]


@_jit
def _interval_distance(min_a, max_a, min_b, max_b):
    return min_b - max_a if min_a < min_b else min_a - max_b


@_jit
def _sat(a, b, rx, ry):
    """``utils.are_polygons_intersecting`` (highway_fastpaths's ``_sat``): intersecting, will intersect,
    translation; ``rx, ry``: displacement of a relative to b."""
    intersecting, will_intersect = True, True
    min_distance, ax, ay = np.inf, 0.0, 0.0
    for which in range(2):
        poly = a if which == 0 else b
        for m in range(4):
            x1, y1, x2, y2 = poly[m, 0], poly[m, 1], poly[m + 1, 0], poly[m + 1, 1]
            nx, ny = -y2 + y1, x2 - x1
            norm = math.sqrt(nx * nx + ny * ny)
            nx, ny = nx / norm, ny / norm
            min_a, max_a, min_b, max_b = np.inf, -np.inf, np.inf, -np.inf
            for q in range(5):
                pa = a[q, 0] * nx + a[q, 1] * ny
                pb = b[q, 0] * nx + b[q, 1] * ny
                min_a, max_a = min(min_a, pa), max(max_a, pa)
                min_b, max_b = min(min_b, pb), max(max_b, pb)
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
                cx = (0.0 + a[0, 0] + a[1, 0] + a[2, 0] + a[3, 0]) / 4 - (
                    0.0 + b[0, 0] + b[1, 0] + b[2, 0] + b[3, 0]) / 4
                cy = (0.0 + a[0, 1] + a[1, 1] + a[2, 1] + a[3, 1]) / 4 - (
                    0.0 + b[0, 1] + b[1, 1] + b[2, 1] + b[3, 1]) / 4
                if cx * nx + cy * ny > 0:
                    ax, ay = nx, ny
                else:
                    ax, ay = -nx, -ny
    return intersecting, will_intersect, min_distance * ax, min_distance * ay


@_jit
def _collisions(xs, ii, P, dt, pa, pb):
    """``FastRoad.step``'s pairwise ``handle_collisions`` (pairs with a collision-checking
    vehicle; highway-fast checks only the ego)."""
    n = xs.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            if ii[i, CHECK] == 0 and ii[j, CHECK] == 0:
                continue
            if math.hypot(xs[j, X] - xs[i, X], xs[j, Y] - xs[i, Y]) > (
                    P[i, P_DIAG] + P[j, P_DIAG]) / 2 + xs[i, V] * dt:
                continue
            _polygon(xs, P, i, pa)
            _polygon(xs, P, j, pb)
            rx = xs[i, V] * math.cos(xs[i, H]) * dt - xs[j, V] * math.cos(xs[j, H]) * dt
            ry = xs[i, V] * math.sin(xs[i, H]) * dt - xs[j, V] * math.sin(xs[j, H]) * dt
            hit, will, tx, ty = _sat(pa, pb, rx, ry)
            if will:
                xs[i, IX], xs[i, IY], ii[i, HASIMP] = tx / 2, ty / 2, 1
                xs[j, IX], xs[j, IY], ii[j, HASIMP] = -tx / 2, -ty / 2, 1
            if hit:
                ii[i, CRASHED] = 1
                ii[j, CRASHED] = 1


@_jit
def _observe(xs, ii, P, L, ego, obs, raw):
    """The ego's raw observables after a decision (``RAW_NAMES``), from which
    :func:`tiebreak.envs.highway.true_terms_batch` and ``features_batch`` compute the reward
    terms and features: bumper-to-bumper gaps as in ``lane_gaps`` (NaN: a lane the road
    lacks), forward and plain speed, heading error, crashed."""
    lane = ii[ego, LANE]
    n_lanes = L.shape[0]
    gaps = np.full((max(n_lanes, 3), 2), np.inf)
    for m in range(n_lanes, 3):
        gaps[m, 0], gaps[m, 1] = np.nan, np.nan
    s_ego = (xs[ego, X] - L[lane, L_SX]) * L[lane, L_DX] + (xs[ego, Y] - L[lane, L_SY]) * L[
        lane, L_DY]
    for v in range(xs.shape[0]):
        if v == ego:
            continue
        s = (xs[v, X] - L[lane, L_SX]) * L[lane, L_DX] + (xs[v, Y] - L[lane, L_SY]) * L[
            lane, L_DY]
        ds = s - s_ego
        gap = max(abs(ds) - 0.5 * (P[ego, P_LEN] + P[v, P_LEN]), 0.0)
        col = 0 if ds >= 0 else 1
        m = ii[v, LANE]
        if gap < gaps[m, col]:
            gaps[m, col] = gap
    for m in range(3):
        raw[R_GAPS + 2 * m] = gaps[m, 0]
        raw[R_GAPS + 2 * m + 1] = gaps[m, 1]
    raw[R_AHEAD] = gaps[lane, 0]
    raw[R_VFWD] = xs[ego, V] * math.cos(xs[ego, H])
    raw[R_SPEED] = xs[ego, V]
    raw[R_HEADING] = _wrap(xs[ego, H] - L[lane, L_HEAD])
    raw[R_CRASHED] = float(ii[ego, CRASHED])
    _kinematics(xs, ii, P, L, ego, obs, raw)


@_jit
def _kinematics(xs, ii, P, L, ego, obs, raw):
    """``KinematicObservation.observe`` (default settings: sorted, relative, normalised,
    clipped, not seeing behind) into ``raw[R_KIN:]``: the ego, then up to 4 vehicles within
    the perception distance and less than two ego lengths behind, nearest first by
    ``|lane_distance_to|`` (ties in road order, as Python's stable sort)."""
    n = xs.shape[0]
    F = len(KIN_FEATURES)
    for q in range(R_KIN, R_KIN + KIN_VEHICLES * F):
        raw[q] = 0.0
    key = np.full(n, np.inf)
    for v in range(n):
        if v == ego:
            continue
        d = _lane_distance(xs, ii, L, ego, v)
        if (math.hypot(xs[v, X] - xs[ego, X], xs[v, Y] - xs[ego, Y]) < obs[0]
                and -2 * P[ego, P_LEN] < d):
            key[v] = abs(d)
    rows = np.full(KIN_VEHICLES, -1)
    rows[0] = ego
    for r in range(1, KIN_VEHICLES):
        best = -1
        for v in range(n):
            if key[v] < np.inf and (best < 0 or key[v] < key[best]):
                best = v
        if best < 0:
            break
        rows[r] = best
        key[best] = np.inf
    half = (obs[1], obs[2], obs[3], obs[3])
    origin = np.zeros(4)
    for r in range(KIN_VEHICLES):
        v = rows[r]
        if v < 0:
            break
        h = xs[v, H]
        vals = (xs[v, X], xs[v, Y], xs[v, V] * math.cos(h), xs[v, V] * math.sin(h))
        base = R_KIN + r * F
        raw[base] = 1.0
        for f in range(4):
            if r == 0:  # the ego's row is absolute, the others relative to it
                origin[f] = vals[f]
                val = vals[f]
            else:
                val = vals[f] - origin[f]
            val = -1 + (val + half[f]) * 2 / (2 * half[f])
            raw[base + 1 + f] = min(max(val, -1.0), 1.0)


@_jit
def _decision(xs, ii, P, L, act, ego, ts, a_std, s_std, dt, frames, meta, noise, ptr):
    """``AbstractEnv._simulate(meta)``: the frames of one decision; returns the noise pointer."""
    n = xs.shape[0]
    pa, pb = np.zeros((5, 2)), np.zeros((5, 2))
    for f in range(frames):
        if f == 0:  # the action type forwards the meta-action first
            _ego_act(xs, ii, P, L, act, ego, meta, ts)
            ptr = _noise(xs, ii, P, act, ego, a_std, s_std, noise, ptr)
        for k in range(n):  # Road.act
            if k == ego:
                _ego_act(xs, ii, P, L, act, k, -1, ts)
            else:
                _idm_act(xs, ii, P, L, act, k)
            ptr = _noise(xs, ii, P, act, k, a_std, s_std, noise, ptr)
        for k in range(n):  # Road.step
            _step(xs, ii, P, L, act, k, dt)
        _collisions(xs, ii, P, dt, pa, pb)
    return ptr


@_jit
def _simulate(x0, i0, P, L, ego, ts, a_std, s_std, dt, frames, first, continuation, decisions,
              noise, obs, raw, done):
    act = np.zeros((x0.shape[0], 2))
    for c in range(first.shape[0]):
        xs, ii = x0.copy(), i0.copy()
        ptr = 0
        for d in range(decisions):
            meta = first[c] if d == 0 else continuation
            ptr = _decision(xs, ii, P, L, act, ego, ts, a_std, s_std, dt, frames, meta,
                            noise[c], ptr)
            _observe(xs, ii, P, L, ego, obs, raw[c, d])
            done[c] = d + 1
            if ii[ego, CRASHED] != 0:
                break


def advance(env: Any, action: int) -> bool:
    """``env.unwrapped._simulate(action)`` through the kernel, written back into the env's
    vehicles (positions, headings, speeds, lanes, targets, timers, actions, crashes, impacts)
    and drawing from the road's generator exactly what the simulator would; ``False`` (nothing
    changed) where the kernel does not model the env."""
    base = getattr(env, "unwrapped", env)
    if not isinstance(action, int | np.integer) or not 0 <= int(action) < 5:
        return False  # highway-env's own code raises on it
    state = extract(base, (-math.inf, math.inf), 0)
    if state is None:
        return False
    road = base.road
    m = draws_per_copy(state, 1)
    probe = np.random.Generator(type(road.np_random.bit_generator)())
    probe.bit_generator.state = road.np_random.bit_generator.state
    noise = probe.normal(size=m)
    xs, ii = state.x.copy(), state.i.copy()
    act = np.zeros((len(xs), 2))
    ptr = _decision(xs, ii, state.p, state.lanes, act, state.ego, state.target_speeds,
                    state.noise[0], state.noise[1], state.dt, state.frames, int(action), noise, 0)
    if ptr:
        road.np_random.normal(size=ptr)  # consume what the simulator would have drawn
    graph = road.network.graph
    _from = next(iter(graph))
    _to = next(iter(graph[_from]))
    lanes = graph[_from][_to]
    for k, v in enumerate(road.vehicles):
        v.position[0], v.position[1] = xs[k, X], xs[k, Y]
        v.heading, v.speed, v.target_speed = float(xs[k, H]), float(xs[k, V]), float(xs[k, TS])
        if ii[k, IDM]:
            v.timer = float(xs[k, TIMER])
        v.lane_index = (_from, _to, int(ii[k, LANE]))
        v.lane = lanes[int(ii[k, LANE])]
        v.target_lane_index = (_from, _to, int(ii[k, TLANE]))
        v.crashed = bool(ii[k, CRASHED])
        v.impact = np.array([xs[k, IX], xs[k, IY]]) if ii[k, HASIMP] else None
        v.action = {"steering": float(act[k, 0]), "acceleration": float(act[k, 1])}
    ego = road.vehicles[state.ego]
    if int(action) in (3, 4):  # MDPVehicle.speed_index follows the target speed
        ego.speed_index = int(np.argmin(np.abs(state.target_speeds - ego.target_speed)))
    base.steps += state.frames
    return True
