"""Scripted driver personas for highway-env (reproducible demonstrators, Tripathi 2023 §4.2.3).

A driver is a small rule-based controller over highway-env's meta-actions with parameters
(desired speed, time headway, lane-change eagerness, whether it checks the gap behind before
changing lanes) and per-episode randomness (parameters jittered from the episode's seed, plus a
per-decision chance of an impulsive action). The defaults (``conf/personas/highway.yaml``):

* ``crasher`` — the thesis's "bad" driver: speeding, tailgating, overtaking without looking;
* ``aggressive`` — occasional speeding, frequent lane changes, short gaps, but it checks the
  lane it moves into;
* ``cautious`` — moderate speed, long gaps, rare lane changes.

Every driver but the crasher escapes a closing gap that braking cannot open (highway-env's
slowest target speed, 20 m/s, is faster than a jam) by a lane change into a free side lane;
without it the aggressive driver ran into slow vehicles far more often. A driver with
``lookahead > 0`` also looks that many decisions ahead before it acts: where the rule's action
leads to a crash that another action avoids more often, it takes the least risky action
instead (the aggressive driver's "short gaps, but no crash"). The look is a lookahead planner
whose score is the crash probability (:func:`tiebreak.tasks.highway_episodes.crash_lookahead`),
passed in as a function so that this module needs no simulator. A fourth driver is a config
entry (``personas.<name>.driver``: the fields of :class:`DriverParams`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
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
    escape_ttc: float = 3.0  # s to collision with the vehicle ahead below which a driver that
                             # cannot brake further (at the slowest target speed) changes lanes
    escape_gap: float = 6.0  # m free ahead and behind in the lane it escapes into
    escapes: bool = True  # whether it escapes at all (the crasher does not)
    lookahead: int = 0  # decisions it looks ahead for a crash before acting (0: it does not)
    lookahead_samples: int = 4  # noise samples of that look, for every candidate action

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> DriverParams:
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f"unknown driver parameter(s) {sorted(unknown)}; expected {sorted(names)}")
        out = cls(**{k: type(getattr(cls(), k))(v) for k, v in cfg.items()})
        if out.lookahead < 0 or out.lookahead_samples < 1:
            raise ValueError(f"driver lookahead={out.lookahead} and lookahead_samples="
                             f"{out.lookahead_samples}: must be >= 0 and >= 1")
        return out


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

    def __init__(self, params: DriverParams,
                 crash_risk: Callable[[Any], np.ndarray] | None = None):
        """``crash_risk(env)``: each action's probability of a crash within the driver's
        lookahead (not finite for the lane changes off the road's edge, which change nothing);
        used where ``lookahead > 0``."""
        self.base = params
        self.params = params
        self.crash_risk = crash_risk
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
        a = self._rule(env)
        if self.params.lookahead <= 0 or self.crash_risk is None:
            return a
        return self._looked(self.crash_risk(env), a)

    @staticmethod
    def _looked(risk: np.ndarray, a: int) -> int:
        """The rule's action ``a`` unless the lookahead foresees a crash after it that another
        action avoids more often: then the least risky action, IDLE before SLOWER before the
        rest on ties (a driver who sees the crash coming keeps the wheel straight or brakes)."""
        risk = np.where(np.isfinite(risk), risk, risk[IDLE])  # a no-op is IDLE
        if risk[a] <= risk.min() + 1e-9:
            return a
        for b in (IDLE, SLOWER, LANE_LEFT, LANE_RIGHT, FASTER):
            if risk[b] <= risk.min() + 1e-9:
                return b
        return a

    def _rule(self, env: Any) -> int:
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
        escape = self._escape(base, ahead, front_speed)
        if escape is not None:
            return escape
        if ahead < desired or ego.speed > p.target_speed + 2.5:
            return SLOWER
        if ego.speed < p.target_speed - 2.5 and ahead > desired + 5.0:
            return FASTER
        return IDLE

    def _escape(self, base: Any, ahead: float, front_speed: float) -> int | None:
        """A lane change out of a closing gap that braking cannot open: highway-env's slowest
        target speed (20 m/s by default) is faster than a jammed vehicle ahead, so SLOWER alone
        runs into it. Into the side lane with the most room ahead, if it has ``escape_gap``
        free both ways; None when there is no need or no room."""
        p, ego = self.params, base.vehicle
        closing = ego.speed - front_speed
        speeds = getattr(base.action_type, "target_speeds", None)
        floor = float(np.min(speeds)) if speeds is not None else 20.0
        if not p.escapes or closing <= 0 or ahead / closing >= p.escape_ttc or (
                ego.target_speed > floor + 1e-6):
            return None
        best, room = None, ahead
        for side in base.road.network.side_lanes(ego.lane_index):
            s_ahead, s_behind, _ = _gaps(base, side)
            if s_ahead > room and s_ahead > p.escape_gap and s_behind > p.escape_gap:
                best, room = side, s_ahead
        if best is None:
            return None
        return LANE_LEFT if best[2] < ego.lane_index[2] else LANE_RIGHT
