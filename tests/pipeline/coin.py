"""A minimal task without any env: a policy is a crash probability ``q``; an episode is one
step paying ``1 + noise`` or, on a crash, ``-10`` (the pipeline sees only the protocol)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from tiebreak.store import Artifact, Outputs
from tiebreak.tasks import Recovered, Task
from tiebreak.trajectories import Episodes

CRASH = -10.0


def episodes(q: float, n: int, seeds: np.random.SeedSequence) -> Episodes:
    rng = np.random.default_rng(seeds)
    crash = rng.random(n) < q
    reward = np.where(crash, CRASH, 1.0 + 0.1 * rng.standard_normal(n))
    return Episodes(np.zeros((n, 1), np.int64), reward[:, None], np.ones(n, np.int64), crash,
                    features=np.stack([np.zeros(n), crash.astype(float)], 1)[:, :, None])


class CoinTask(Task):
    kind = "coin"
    learners = ("qlearning", "value_iteration")  # the real config's default learner group
    measures = {"crash_rate": "crashes"}

    @property
    def n_actions(self) -> int:
        return 1

    def train(self) -> Outputs:
        return Outputs(json={"policy": {"q": 0.0}}, summary={"q": 0.0})

    def optimal_policy(self, train: Artifact) -> float:
        return float(train.json("policy")["q"])

    def demonstrate(self, name: str, persona: Mapping[str, Any], n: int,
                    seeds: np.random.SeedSequence) -> Episodes:
        if n == 13:  # a task that fails at run time (tests of the multirun's error handling)
            raise RuntimeError("unlucky number of demonstrations")
        return episodes(float(persona["params"]["q"]), n, seeds)

    def recover(self, demos: Episodes, setup: Mapping[str, np.ndarray]) -> Recovered:
        q = float(demos.terminated.mean())  # the maximum-likelihood crash probability
        return Recovered({"q": np.array([q]), "loss": np.zeros(1), "grad_norm": np.zeros(1)},
                         {"q": q})

    def user_policy(self, recovered: Mapping[str, np.ndarray]) -> float:
        return float(recovered["q"][0])

    def rollout(self, policy: float, n: int, seeds: np.random.SeedSequence, label: str,
                known: Episodes | None = None) -> Episodes:
        return episodes(policy, n, seeds)

    def value(self, policy: float, episodes: Episodes) -> float:
        return float(episodes.returns().mean())

    def measure(self, policy: float | None, episodes: Episodes) -> dict[str, float]:
        return {"crash_rate": float(episodes.terminated.mean())}
