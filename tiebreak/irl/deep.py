"""Deep MaxEnt IRL on tabular MDPs (Wulfmeier et al. 2016; Algorithm 1 of Tripathi 2023).

A torch network ``r = g_theta(phi(s))`` (default: two fully-connected layers with a sigmoid
between them) replaces the linear reward. Each iteration runs the same exact passes as
:mod:`tiebreak.irl.maxent` on the current reward and back-propagates the state-visitation
difference through the network::

    dL/dr(s) = E[D(s)] - D_demo(s)            (Wulfmeier 2016, eq. 11; sign: L is minimised)
    dL/dtheta = sum_s dL/dr(s) · dr(s)/dtheta

where ``D`` are discounted arrival counts. ``L(theta) = p0·V_0(r_theta) - r_theta·D_demo`` is
the same dual objective, so the gradient is exact (checked against finite differences).
The sink keeps reward 0 (its features are zero, but a network's bias is not, so it is masked).
Weight decay and early stopping (best iterate by the objective) are in config.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tiebreak.irl.soft_planner import SoftPlanner
from tiebreak.mdp import TabularMDP
from tiebreak.trajectories import Episodes


@dataclass(frozen=True)
class DeepMaxEntResult:
    rewards: np.ndarray
    """``[S]`` recovered arrival reward (0 in the sink)."""
    loss: np.ndarray
    """``[iterations run]`` dual objective."""
    grad_norm: np.ndarray
    """``[iterations run]`` ``||E[D] - D_demo||`` (gradient w.r.t. the reward)."""
    best_iteration: int
    """The iterate whose reward is returned (lowest objective)."""
    state_dict: dict[str, np.ndarray]
    """Network weights of that iterate."""


def demo_visitation(n_states: int, demos: Episodes, gamma: float) -> np.ndarray:
    """``D_demo(s) = mean_i sum_{t<len_i} gamma^t 1[s^i_{t+1} = s]``."""
    H = demos.actions.shape[1]
    w = (np.arange(H)[None, :] < demos.lengths[:, None]) * gamma ** np.arange(H)[None, :]
    return np.bincount(demos.states[:, 1:].ravel(), weights=w.ravel(),
                       minlength=n_states) / len(demos)


def dense_features(mdp: TabularMDP) -> np.ndarray:
    """``[S, F]`` features as a dense array (a network takes dense inputs)."""
    f = mdp.features
    return f.toarray() if hasattr(f, "toarray") else np.asarray(f, float)


def make_network(n_features: int, hidden: Sequence[int], seed: int):
    import torch

    torch.manual_seed(seed)
    layers: list = []
    width = n_features
    for h in hidden:
        layers += [torch.nn.Linear(width, int(h)), torch.nn.Sigmoid()]
        width = int(h)
    layers.append(torch.nn.Linear(width, 1))
    return torch.nn.Sequential(*layers).double()


def deep_maxent_irl(mdp: TabularMDP, demos: Episodes, gamma: float,
                    hidden: Sequence[int] = (32,), iterations: int = 300, lr: float = 0.01,
                    weight_decay: float = 1e-4, patience: int | None = None, seed: int = 0,
                    backend: str = "auto") -> DeepMaxEntResult:
    import torch

    torch.set_num_threads(1)
    demos.validate(mdp.n_actions, mdp.n_states)
    D_demo = demo_visitation(mdp.n_states, demos, gamma)
    plan = SoftPlanner(mdp.transitions, mdp.terminal, mdp.start, mdp.horizon, gamma, backend)
    net = make_network(mdp.features.shape[1], hidden, seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    phi = torch.as_tensor(dense_features(mdp), dtype=torch.float64)
    mask = torch.ones(mdp.n_states, dtype=torch.float64)
    mask[mdp.sink] = 0.0
    losses, norms = [], []
    best = (np.inf, 0, None, None)
    for it in range(iterations):
        r = net(phi).squeeze(-1) * mask
        r_np = r.detach().numpy()
        v0, visits = plan(r_np)
        grad_r = visits - D_demo
        loss = v0 - r_np @ D_demo
        losses.append(loss)
        norms.append(float(np.linalg.norm(grad_r)))
        if loss < best[0] - 1e-9:
            best = (loss, it, r_np.copy(), {k: v.detach().numpy().copy()
                                            for k, v in net.state_dict().items()})
        elif patience is not None and it - best[1] >= patience:
            break
        opt.zero_grad()
        r.backward(torch.as_tensor(grad_r))
        opt.step()
    _, best_it, rewards, state = best
    if rewards is None or not np.all(np.isfinite(rewards)):
        raise FloatingPointError("deep MaxEnt IRL diverged; lower irl.lr")
    return DeepMaxEntResult(rewards, np.array(losses), np.array(norms), best_it, state)


def dual_objective(mdp: TabularMDP, net, D_demo: np.ndarray, gamma: float) -> float:
    """``p0·V_0(r) - r·D_demo`` for a network (finite-difference checks)."""
    import torch

    phi = torch.as_tensor(dense_features(mdp), dtype=torch.float64)
    with torch.no_grad():
        r = net(phi).squeeze(-1).numpy().copy()
    r[mdp.sink] = 0.0
    v0, _ = SoftPlanner(mdp.transitions, mdp.terminal, mdp.start, mdp.horizon, gamma)(r)
    return v0 - r @ D_demo
