"""The highway driving task of "Breaking the Tie" (Tripathi 2023, §4.2) on highway-env.

The simulator is highway-env's ``highway-fast-v0`` (:class:`~highway_env.envs.HighwayEnvFast`):
a straight 3-lane highway, 5 Hz simulation, 1 Hz policy, 30 s episodes, other vehicles driven by
IDM (longitudinal) and MOBIL (lane changes), a Kinematics observation and the ``Discrete(5)``
meta-actions ``{0: LANE_LEFT, 1: IDLE, 2: LANE_RIGHT, 3: FASTER, 4: SLOWER}``.

Noise model
    Every vehicle, the ego vehicle included, adds zero-mean Gaussian noise to the acceleration
    [m/s²] and steering angle [rad] its controller commands, redrawn at every control update
    (each simulation frame, 5 Hz): ``a += N(0, accel_std²)``, ``δ += N(0, steering_std²)``
    (steering then clipped to the controller's ±60°). Draws come from the road's RNG
    (``env.road.np_random``, the env's seeded generator), so ``reset(seed=s)`` reproduces an
    episode exactly; with both stds 0 nothing is drawn and the env equals the plain
    ``highway-fast-v0``. Crashed vehicles get no noise.

True reward (:class:`TrueRewardWrapper`), ``r = Σ_k w_k · term_k`` with the raw terms
    - ``speed``: forward speed linearly mapped from ``reward.speed_range`` to [0, 1], clipped;
    - ``distance``: shortfall ``clip(1 - gap / safe_gap, 0, 1)`` of the bumper-to-bumper gap to
      the vehicle ahead in the ego lane, ``safe_gap = safe_distance + safe_time_gap · speed``
      (0 when the lane ahead is free);
    - ``lane_change``: 1 when the action is LANE_LEFT or LANE_RIGHT;
    - ``collision``: 1 when the ego vehicle has crashed;
    - ``completion``: 1 when the episode ends by time (``truncated``) without a collision.
    Weights are signed (penalties negative) and live in ``DEFAULT_CONFIG["reward"]``.

Features φ (:func:`features`, :data:`FEATURE_NAMES`), 9 values in [0, 1]
    ``gap_front_lane{i}``/``gap_rear_lane{i}`` for absolute lanes i = 0, 1, 2 (0 = leftmost):
    bumper-to-bumper gap between the ego and the nearest vehicle ahead / behind it in lane i,
    ``min(gap, max_gap) / max_gap`` (1 = free up to ``max_gap``, 0 = touching; a lane the road
    does not have is 0); ``speed``: 1 inside ``features.speed_range``, decaying linearly to 0
    over ``features.speed_decay`` outside it; ``heading``: ``1 - min(|Δψ| / max_heading, 1)``
    with Δψ the ego heading relative to its lane; ``collision``: 1 if crashed, else 0.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnvFast
from highway_env.road.lane import StraightLane
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

from tiebreak.envs import lookahead_kernel
from tiebreak.envs.highway_fastpaths import (
    FastIDMMixin,
    FastKinematicObservation,
    FastRoad,
    FastSteeringMixin,
    speed_up,
)
from tiebreak.envs.highway_fastpaths import supported as highway_fastpaths_supported
from tiebreak.options import NETWORK_INPUTS

__all__ = [
    "DEFAULT_CONFIG",
    "FEATURE_NAMES",
    "REWARD_TERMS",
    "NoisyHighwayEnv",
    "NoisyIDMVehicle",
    "NoisyMDPVehicle",
    "TrueRewardWrapper",
    "features",
    "features_batch",
    "observation_inputs",
    "raw_observables",
    "lane_gaps",
    "make_highway_env",
    "true_reward_terms",
    "true_terms_batch",
]

N_LANES = 3
LANE_CHANGE_ACTIONS = (0, 2)  # LANE_LEFT, LANE_RIGHT of DiscreteMetaAction
REWARD_TERMS: tuple[str, ...] = ("speed", "distance", "lane_change", "collision", "completion")
FEATURE_NAMES: tuple[str, ...] = (
    *(f"gap_{side}_lane{i}" for i in range(N_LANES) for side in ("front", "rear")),
    "speed",
    "heading",
    "collision",
)

DEFAULT_CONFIG: dict[str, Any] = {
    # highway-env's own config, layered over highway-fast-v0's defaults
    "highway": {
        "observation": {"type": "Kinematics"},
        "action": {"type": "DiscreteMetaAction"},
        "lanes_count": 3,
        "vehicles_count": 20,  # other vehicles
        "vehicles_density": 1.0,
        "duration": 30,  # [s] episode length (truncation)
        "policy_frequency": 1,  # [Hz] decisions
        "simulation_frequency": 5,  # [Hz] integration / noise redraw
        "ego_spacing": 1.5,
        "initial_lane_id": None,  # None: random lane
        "other_vehicles_type": "tiebreak.envs.highway.NoisyIDMVehicle",
        "fast_sim": True,  # tiebreak.envs.highway_fastpaths code paths (the same model, faster steps)
        "compiled_sim": True,  # with fast_sim: env steps in tiebreak.envs.lookahead_kernel's kernel
    },
    # Gaussian control noise on all vehicles, redrawn every simulation frame
    "noise": {
        "accel_std": 0.5,  # [m/s²]
        "steering_std": 0.01,  # [rad]
    },
    # true reward: signed weights of the raw terms (REWARD_TERMS) and their parameters
    "reward": {
        "speed": 1.0,  # per step, raw in [0, 1]
        "distance": -1.0,  # per step, raw shortfall in [0, 1]
        "lane_change": -0.2,  # per lane-change action
        "collision": -10.0,  # on crash
        "completion": 10.0,  # at a collision-free time-out
        "speed_range": [20.0, 30.0],  # [m/s] forward speed mapped to [0, 1]
        "safe_distance": 10.0,  # [m] standstill part of the safe gap
        "safe_time_gap": 1.5,  # [s] speed-proportional part of the safe gap
    },
    # normalisation constants of the features φ
    "features": {
        "max_gap": 100.0,  # [m] gap counted as free road
        "speed_range": [25.0, 30.0],  # [m/s] speed feature is 1 inside
        "speed_decay": 10.0,  # [m/s] linear decay to 0 outside the range
        "max_heading": 0.2,  # [rad] |heading - lane heading| at which the feature is 0
    },
}


# ----------------------------------------------------------------------------- config helpers


def _plain(obj: Any) -> Any:
    """Plain ``dict``/``list`` copy of nested mappings and sequences (e.g. OmegaConf configs)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        return [_plain(v) for v in obj]
    return obj


def _merge(base: dict, over: Mapping) -> dict:
    """Recursive update of a copy of ``base`` with ``over``."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(out.get(k), dict) and isinstance(v, dict) else v
    return out


def resolve_config(config: Mapping | None = None) -> dict[str, Any]:
    """``DEFAULT_CONFIG`` deep-updated with ``config`` (a mapping or OmegaConf ``DictConfig``).

    Raises ``ValueError`` on unknown sections or unknown keys of ``noise``/``reward``/``features``
    (``highway`` accepts any highway-env key).
    """
    cfg = _plain(config or {})
    unknown = set(cfg) - set(DEFAULT_CONFIG)
    if unknown:
        raise ValueError(f"unknown highway config sections {sorted(unknown)}; "
                         f"expected {sorted(DEFAULT_CONFIG)}")
    for section in ("noise", "reward", "features"):
        bad = set(cfg.get(section) or {}) - set(DEFAULT_CONFIG[section])
        if bad:
            raise ValueError(f"unknown keys {sorted(bad)} in highway config section {section!r}")
    out = _merge(DEFAULT_CONFIG, cfg)
    for k in ("accel_std", "steering_std"):
        if float(out["noise"][k]) < 0:
            raise ValueError(f"noise.{k} must be >= 0, got {out['noise'][k]}")
    return out


# ----------------------------------------------------------------------------- noisy vehicles


def _add_noise(vehicle: ControlledVehicle) -> None:
    """Add the road's Gaussian control noise to ``vehicle.action`` (in place, seeded RNG)."""
    a_std, s_std = getattr(vehicle.road, "noise_std", (0.0, 0.0))
    if vehicle.crashed or (a_std == 0.0 and s_std == 0.0):
        return
    da, ds = vehicle.road.np_random.normal(size=2)
    action = dict(vehicle.action)
    action["acceleration"] = float(action["acceleration"]) + a_std * float(da)
    steering = float(action["steering"]) + s_std * float(ds)
    action["steering"] = min(max(steering, -vehicle.MAX_STEERING_ANGLE),
                             vehicle.MAX_STEERING_ANGLE)
    vehicle.action = action


class NoisyIDMVehicle(FastIDMMixin, IDMVehicle):
    """IDM/MOBIL vehicle whose commanded acceleration and steering get Gaussian noise."""

    BATCHSIM_MODEL = "idm"  # tiebreak.envs.lookahead_kernel's kernel models exactly this class

    def act(self, action: dict | str | None = None) -> None:
        if isinstance(self.road, FastRoad):
            self._idm_act()
        else:
            super().act(action)
        _add_noise(self)

    def step(self, dt: float) -> None:
        if isinstance(self.road, FastRoad):
            self.timer += dt  # IDMVehicle.step
            self._kinematic_step(dt)
        else:
            super().step(dt)


class NoisyMDPVehicle(FastSteeringMixin, MDPVehicle):
    """The ego vehicle (meta-action ``MDPVehicle``) with the same control noise."""

    BATCHSIM_MODEL = "mdp"

    def act(self, action: dict | str | None = None) -> None:
        super().act(action)
        _add_noise(self)

    def step(self, dt: float) -> None:
        if isinstance(self.road, FastRoad):
            self._kinematic_step(dt)
        else:
            super().step(dt)


class NoisyHighwayEnv(HighwayEnvFast):
    """``highway-fast-v0`` with control noise on all vehicles (``config["noise"]``).

    Other vehicles come from ``other_vehicles_type`` (:class:`NoisyIDMVehicle` by default); the
    ego vehicle highway-env creates is replaced by a :class:`NoisyMDPVehicle` at the same state
    (no RNG draws, so noise 0 reproduces the plain env).
    """

    BATCHSIM_MODEL = "env"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(copy.deepcopy(DEFAULT_CONFIG["highway"]))
        cfg["noise"] = dict(DEFAULT_CONFIG["noise"])
        return cfg

    def define_spaces(self) -> None:
        super().define_spaces()
        if self._fast() and type(self.observation_type) is KinematicObservation:
            self.observation_type.__class__ = FastKinematicObservation

    def _create_road(self) -> None:
        super()._create_road()
        noise = self.config.get("noise") or {}
        self.road.noise_std = (float(noise.get("accel_std", 0.0)),
                               float(noise.get("steering_std", 0.0)))
        if self._fast():
            speed_up(self.road)

    def _fast(self) -> bool:
        return bool(self.config.get("fast_sim", False)) and highway_fastpaths_supported()

    def _simulate(self, action: Any = None) -> None:
        """Steps through :func:`tiebreak.envs.lookahead_kernel.advance` (the same model compiled) when
        ``compiled_sim`` is on and nothing is rendered; anything it does not model, and every
        intermediate frame a viewer would draw, runs highway-env's own loop."""
        if (action is not None and self.config.get("compiled_sim", False) and self._fast()
                and self.render_mode is None and getattr(self, "viewer", None) is None
                and not self.road.record_history and not self.config.get("manual_control")):
            if lookahead_kernel.advance(self, action):
                return
        super()._simulate(action)

    def _create_vehicles(self) -> None:
        super()._create_vehicles()
        speeds = getattr(self.action_type, "target_speeds", None)
        for i, ego in enumerate(self.controlled_vehicles):
            if not isinstance(ego, MDPVehicle) or isinstance(ego, NoisyMDPVehicle):
                continue  # continuous actions etc.: keep highway-env's vehicle
            noisy = NoisyMDPVehicle(self.road, ego.position, ego.heading, ego.speed,
                                    target_speeds=speeds if speeds is not None
                                    else ego.target_speeds)
            self.road.vehicles[self.road.vehicles.index(ego)] = noisy
            self.controlled_vehicles[i] = noisy


# ----------------------------------------------------------------------------- features


def _n_road_lanes(env: gym.Env) -> int:
    """Number of lanes of the ego's road segment."""
    _from, _to, _ = env.unwrapped.vehicle.lane_index
    return len(env.unwrapped.road.network.graph[_from][_to])


def lane_gaps(env: gym.Env) -> np.ndarray:
    """``[lanes, 2]`` bumper-to-bumper gaps [m] from the ego to the nearest vehicle ahead
    (column 0) and behind (column 1) in each absolute lane of its road; ``inf`` where there is none, 0 where
    the vehicles overlap. Longitudinal positions are projected on the ego lane (parallel lanes);
    a vehicle belongs to its closest lane, and one exactly alongside counts as ahead."""
    u = env.unwrapped
    ego, road = u.vehicle, u.road
    n_lanes = _n_road_lanes(u)
    gaps = np.full((n_lanes, 2), np.inf)
    others = [v for v in road.vehicles if v is not ego]
    if not others:
        return gaps
    lane = road.network.get_lane(ego.lane_index)
    pos = np.array([v.position for v in others])
    if isinstance(lane, StraightLane):
        s = (pos - lane.start) @ lane.direction
        s_ego = float((ego.position - lane.start) @ lane.direction)
    else:
        s = np.array([lane.local_coordinates(p)[0] for p in pos])
        s_ego = float(lane.local_coordinates(ego.position)[0])
    ids = np.array([v.lane_index[2] if v.lane_index else -1 for v in others])
    half = 0.5 * (ego.LENGTH + np.array([v.LENGTH for v in others]))
    ds = s - s_ego
    gap = np.maximum(np.abs(ds) - half, 0.0)
    ahead = ds >= 0
    for i in range(n_lanes):
        m = ids == i
        if (m & ahead).any():
            gaps[i, 0] = gap[m & ahead].min()
        if (m & ~ahead).any():
            gaps[i, 1] = gap[m & ~ahead].min()
    return gaps


def _heading_error(env: gym.Env) -> float:
    """Ego heading relative to its lane's heading [rad], wrapped to [-π, π)."""
    ego = env.unwrapped.vehicle
    lane = env.unwrapped.road.network.get_lane(ego.lane_index)
    s = lane.local_coordinates(ego.position)[0]
    return float(utils.wrap_to_pi(ego.heading - lane.heading_at(s)))


def features(env: gym.Env, params: Mapping | None = None,
             gaps: np.ndarray | None = None) -> np.ndarray:
    """φ of the current simulator state of ``env.unwrapped``: ``[9]`` floats in [0, 1] named by
    :data:`FEATURE_NAMES`.

    - ``gap_front_lane{i}``, ``gap_rear_lane{i}`` (i = 0, 1, 2, absolute lane index, 0 =
      leftmost): ``min(gap, max_gap) / max_gap`` of the bumper-to-bumper gap to the nearest
      vehicle ahead / behind the ego in lane i (see :func:`lane_gaps`); 1 = free road, 0 =
      touching; every lane counts, adjacent to the ego or not; a lane the road lacks is 0.
    - ``speed``: 1 while the forward speed is inside ``speed_range``, falling linearly to 0
      over ``speed_decay`` [m/s] below or above it.
    - ``heading``: ``1 - min(|Δψ| / max_heading, 1)``, Δψ the heading relative to the lane
      (1 = driving straight along the lane).
    - ``collision``: 1 if the ego vehicle has crashed, else 0.

    ``params`` overrides ``DEFAULT_CONFIG["features"]``; ``gaps``: :func:`lane_gaps` of this
    state where the caller has them.
    """
    p = {**DEFAULT_CONFIG["features"], **_plain(params or {})}
    u = env.unwrapped
    ego = u.vehicle
    g = (lane_gaps(u) if gaps is None else gaps)[:N_LANES]
    phi_gap = np.zeros((N_LANES, 2))  # lanes the road lacks stay 0
    phi_gap[: len(g)] = np.minimum(g, p["max_gap"]) / p["max_gap"]
    v = ego.speed * np.cos(ego.heading)
    lo, hi = p["speed_range"]
    outside = max(lo - v, v - hi, 0.0)
    phi_speed = max(1.0 - outside / p["speed_decay"], 0.0)
    phi_heading = 1.0 - min(abs(_heading_error(u)) / p["max_heading"], 1.0)
    return np.concatenate([phi_gap.ravel(), [phi_speed, phi_heading, float(ego.crashed)]])


def raw_observables(env: gym.Env, gaps: np.ndarray | None = None) -> np.ndarray:
    """The raw observables of the current state, ``[N_RAW]`` named by
    :data:`tiebreak.envs.lookahead_kernel.RAW_NAMES` (what the compiled lookahead returns after
    each decision): every lane's gaps ahead and behind [m] (``inf``: none, NaN: a lane the road
    lacks), the gap ahead in the ego's lane [m], forward and plain speed [m/s], heading error
    [rad], crashed, then highway-env's ``Kinematics`` observation on its default settings
    (:data:`~tiebreak.envs.lookahead_kernel.KIN_FEATURES` of 5 vehicles, row by row). ``gaps``:
    :func:`lane_gaps` of this state where the caller has them."""
    u = env.unwrapped
    ego = u.vehicle
    g = lane_gaps(u) if gaps is None else gaps
    gaps = np.full((N_LANES, 2), np.nan)
    gaps[: min(len(g), N_LANES)] = g[:N_LANES]
    kin = FastKinematicObservation(u).observe64()  # highway-env's defaults, whatever env observes
    return np.array([*gaps.ravel(), g[ego.lane_index[2], 0], ego.speed * np.cos(ego.heading),
                     ego.speed, _heading_error(u), float(ego.crashed), *kin.ravel()])


def observation_inputs(raw: np.ndarray, params: Mapping | None = None,
                       inputs: str = "raw") -> np.ndarray:
    """The inputs of a reward network of the observables (``irl=deep_choice``) from ``raw``
    ``[..., N_RAW]``.

    ``inputs="raw"`` -> ``[..., 11]``: gaps ``min(gap, max_gap) / max_gap`` (0 for a lane the
    road lacks), speeds over the top of ``features.speed_range``, the heading error over
    ``max_heading``, crashed as it is: each of order 1, none shaped by hand beyond its scale.

    ``inputs="kinematics"`` -> ``[..., 23]``: highway-env's ``Kinematics`` observation as the
    env normalises it, less the ego row's presence (always 1) and absolute x (the distance
    driven, which a straight highway's reward does not depend on): the ego's lateral position
    and velocity, and the relative position and velocity of the 4 nearest vehicles (0 where
    absent), with no gap, lane or crash computed for the network."""
    k = lookahead_kernel
    raw = np.asarray(raw, float)
    if raw.shape[-1] != k.N_RAW:
        raise ValueError(f"raw observables of {raw.shape[-1]} columns, not {k.N_RAW}: recorded "
                         "by another tiebreak version")
    if inputs == "kinematics":
        return raw[..., k.R_KIN + 2:k.N_RAW]
    if inputs != "raw":
        raise ValueError(f"unknown network inputs {inputs!r}: expected one of {NETWORK_INPUTS}")
    p = {**DEFAULT_CONFIG["features"], **_plain(params or {})}
    gaps = raw[..., k.R_GAPS:k.R_AHEAD + 1]
    gaps = np.where(np.isnan(gaps), 0.0, np.minimum(gaps, p["max_gap"]) / p["max_gap"])
    top = float(p["speed_range"][1])
    return np.concatenate([gaps, raw[..., k.R_VFWD:k.R_SPEED + 1] / top,
                           raw[..., k.R_HEADING, None] / p["max_heading"],
                           raw[..., k.R_CRASHED, None]], axis=-1)


# ----------------------------------------------------------------------------- true reward


def true_reward_terms(env: gym.Env, action: Any, truncated: bool,
                      params: Mapping | None = None,
                      gaps: np.ndarray | None = None) -> dict[str, float]:
    """Raw (unweighted) true-reward terms of the current state after ``action`` (see module
    docstring); ``truncated``: the episode ended by time. ``params`` overrides
    ``DEFAULT_CONFIG["reward"]``; ``gaps``: :func:`lane_gaps` of this state where the caller
    has them."""
    p = {**DEFAULT_CONFIG["reward"], **_plain(params or {})}
    u = env.unwrapped
    ego = u.vehicle
    v = ego.speed * np.cos(ego.heading)
    speed = float(np.clip(utils.lmap(v, p["speed_range"], [0.0, 1.0]), 0.0, 1.0))
    gap = (lane_gaps(u) if gaps is None else gaps)[ego.lane_index[2], 0]
    safe = p["safe_distance"] + p["safe_time_gap"] * max(ego.speed, 0.0)
    distance = float(np.clip(1.0 - gap / safe, 0.0, 1.0)) if safe > 0 else 0.0
    try:
        lane_change = float(int(action) in LANE_CHANGE_ACTIONS)
    except (TypeError, ValueError):
        lane_change = 0.0
    crashed = bool(ego.crashed)
    return {
        "speed": speed,
        "distance": distance,
        "lane_change": lane_change,
        "collision": float(crashed),
        "completion": float(bool(truncated) and not crashed),
    }


def true_terms_batch(raw: np.ndarray, actions: np.ndarray,
                     params: Mapping | None = None) -> np.ndarray:
    """:func:`true_reward_terms` (not truncated, so ``completion`` is 0) of a batch of the raw
    observables :func:`tiebreak.envs.lookahead_kernel.simulate` returns: ``raw`` ``[..., N_RAW]``,
    ``actions`` broadcastable to ``raw[..., 0]``; ``[..., 5]`` in :data:`REWARD_TERMS` order."""
    p = {**DEFAULT_CONFIG["reward"], **_plain(params or {})}
    lo, hi = p["speed_range"]
    speed = np.clip(0.0 + (raw[..., lookahead_kernel.R_VFWD] - lo) * (1.0 - 0.0) / (hi - lo), 0.0, 1.0)
    safe = p["safe_distance"] + p["safe_time_gap"] * np.maximum(raw[..., lookahead_kernel.R_SPEED], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = np.where(safe > 0,
                            np.clip(1.0 - raw[..., lookahead_kernel.R_AHEAD] / safe, 0.0, 1.0), 0.0)
    lane_change = np.isin(actions, LANE_CHANGE_ACTIONS).astype(float)
    lane_change = np.broadcast_to(lane_change, speed.shape)
    crashed = raw[..., lookahead_kernel.R_CRASHED]
    return np.stack([speed, distance, lane_change, crashed, np.zeros_like(speed)], axis=-1)


def features_batch(raw: np.ndarray, params: Mapping | None = None) -> np.ndarray:
    """:func:`features` of a batch of raw observables (``[..., N_RAW]`` -> ``[..., 9]``)."""
    p = {**DEFAULT_CONFIG["features"], **_plain(params or {})}
    g = raw[..., lookahead_kernel.R_GAPS:lookahead_kernel.R_GAPS + 2 * N_LANES]
    phi_gap = np.where(np.isnan(g), 0.0, np.minimum(g, p["max_gap"]) / p["max_gap"])
    v = raw[..., lookahead_kernel.R_VFWD]
    lo, hi = p["speed_range"]
    outside = np.maximum(np.maximum(lo - v, v - hi), 0.0)
    phi_speed = np.maximum(1.0 - outside / p["speed_decay"], 0.0)
    phi_heading = 1.0 - np.minimum(np.abs(raw[..., lookahead_kernel.R_HEADING]) / p["max_heading"], 1.0)
    return np.concatenate([phi_gap, phi_speed[..., None], phi_heading[..., None],
                           raw[..., lookahead_kernel.R_CRASHED, None]], axis=-1)


class TrueRewardWrapper(gym.Wrapper):
    """Replaces the reward with the task's true reward ``Σ_k w_k · term_k``.

    ``info`` of every step gets ``true_rewards`` (term name -> weighted value, summing to the
    reward), ``collision`` (bool), ``features`` (φ of the new state), ``raw`` (its raw
    observables, :func:`raw_observables`) and ``kinematics``
    (forward speed [m/s], bumper-to-bumper gap to the vehicle ahead in the ego lane [m], inf
    when none); ``reset``'s info gets ``features``. ``reward``/``features`` override ``DEFAULT_CONFIG``'s sections.
    """

    def __init__(self, env: gym.Env, reward: Mapping | None = None,
                 features: Mapping | None = None) -> None:
        super().__init__(env)
        self.reward_params = {**DEFAULT_CONFIG["reward"], **_plain(reward or {})}
        self.feature_params = {**DEFAULT_CONFIG["features"], **_plain(features or {})}
        self.weights = {k: float(self.reward_params[k]) for k in REWARD_TERMS}

    def features(self) -> np.ndarray:
        """φ of the current state (see :func:`features`)."""
        return features(self.env, self.feature_params)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info["features"] = self.features()
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        gaps = lane_gaps(self.env)  # once a step: every measure below reads them
        raw = true_reward_terms(self.env, action, truncated, self.reward_params, gaps)
        weighted = {k: self.weights[k] * raw[k] + 0.0 for k in REWARD_TERMS}  # no -0.0
        info["true_rewards"] = weighted
        info["collision"] = bool(self.env.unwrapped.vehicle.crashed)
        info["features"] = features(self.env, self.feature_params, gaps)
        info["raw"] = raw_observables(self.env, gaps)
        ego = self.env.unwrapped.vehicle
        info["kinematics"] = np.array([ego.speed * np.cos(ego.heading),  # [m/s] forward
                                       gaps[ego.lane_index[2], 0]])  # [m] ahead
        return obs, float(sum(weighted.values())), terminated, truncated, info


# ----------------------------------------------------------------------------- factory


def make_highway_env(config: Mapping | None = None,
                     render_mode: str | None = None) -> gym.Env:
    """The noisy ``highway-fast-v0`` task wrapped in :class:`TrueRewardWrapper`.

    ``config`` (plain mapping or OmegaConf ``DictConfig``) is layered over ``DEFAULT_CONFIG``
    (see :func:`resolve_config`). A module-level function of a plain config, so vector envs and
    subprocesses can build it (e.g. ``functools.partial(make_highway_env, cfg)``).
    """
    cfg = resolve_config(config)
    env = NoisyHighwayEnv(config={**cfg["highway"], "noise": cfg["noise"]},
                          render_mode=render_mode)
    return TrueRewardWrapper(env, cfg["reward"], cfg["features"])
