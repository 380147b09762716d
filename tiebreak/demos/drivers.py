"""Scripted driver personas for highway-env (reproducible demonstrators, Tripathi 2023 §4.2.3).

A driver is a small rule-based controller over highway-env's meta-actions with parameters
(desired speed, time headway, lane-change eagerness, whether it checks the gap behind before
changing lanes) and per-episode randomness (parameters jittered from the episode's seed, plus a
per-decision chance of an impulsive action). The defaults (``conf/personas/highway.yaml``):

* ``crasher`` — the thesis's "bad" driver: speeding, tailgating, overtaking without looking;
* ``aggressive`` — occasional speeding, frequent lane changes, short gaps, but it checks the
  lane it moves into;
* ``cautious`` — moderate speed, long gaps, rare lane changes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)


@dataclass(frozen=True)
class DriverParams:
    target_speed: float = 25.0  # m/s the driver wants to go
    headway: float = 1.5  # s of time gap it keeps to the vehicle ahead
    min_gap: float = 10.0  # m of standstill gap on top of the headway
    overtake_eagerness: float = 0.5  # probability of overtaking when blocked
    side_gap_ahead: float = 25.0  # m free ahead in the target lane to change into it
    side_gap_behind: float = 15.0  # m free behind in the target lane (if it looks)
    checks_behind: bool = True  # looks at the target lane's rear gap before changing
    impulsive: float = 0.05  # per-decision probability of a random action
    speeding: float = 0.0  # per-episode probability of a +5 m/s target speed
    jitter: float = 0.1  # relative per-episode jitter of speed/headway

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> DriverParams:
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f"unknown driver parameter(s) {sorted(unknown)}; expected {sorted(names)}")
        return cls(**{k: type(getattr(cls(), k))(v) for k, v in cfg.items()})


def _gaps(env: Any, lane_index: tuple) -> tuple[float, float, float]:
    """(gap ahead [m], gap behind [m], speed of the vehicle ahead [m/s]) in a lane."""
    ego = env.vehicle
    front, rear = env.road.neighbour_vehicles(ego, lane_index)
    lane = env.road.network.get_lane(lane_index)
    s = lane.local_coordinates(ego.position)[0]
    ahead = lane.local_coordinates(front.position)[0] - s - ego.LENGTH if front else np.inf
    behind = s - lane.local_coordinates(rear.position)[0] - ego.LENGTH if rear else np.inf
    return ahead, behind, (front.speed if front else np.inf)


class ScriptedDriver:
    """A parametrised driving policy; call :meth:`reset` with the episode's seed first."""

    def __init__(self, params: DriverParams):
        self.base = params
        self.params = params
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        p, j = self.base, self.base.jitter
        speed = p.target_speed * (1 + j * self.rng.uniform(-1, 1))
        if self.rng.random() < p.speeding:
            speed += 5.0
        self.params = replace(p, target_speed=speed,
                              headway=max(0.1, p.headway * (1 + j * self.rng.uniform(-1, 1))))

    def act(self, env: Any) -> int:
        p, base = self.params, env.unwrapped
        if self.rng.random() < p.impulsive:
            return int(self.rng.integers(5))
        ego = base.vehicle
        ahead, _, front_speed = _gaps(base, ego.lane_index)
        desired = p.min_gap + p.headway * ego.speed
        if ahead < desired and self.rng.random() < p.overtake_eagerness:
            for side in base.road.network.side_lanes(ego.lane_index):
                s_ahead, s_behind, _ = _gaps(base, side)
                if s_ahead > max(p.side_gap_ahead, ahead) and (
                        not p.checks_behind or s_behind > p.side_gap_behind):
                    return LANE_LEFT if side[2] < ego.lane_index[2] else LANE_RIGHT
        if ahead < desired or ego.speed > p.target_speed + 2.5:
            return SLOWER
        if ego.speed < p.target_speed - 2.5 and ahead > desired + 5.0:
            return FASTER
        return IDLE
