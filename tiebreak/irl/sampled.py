"""Sample-based MaxEnt IRL for continuous states (relative-entropy IRL, Boularias et al. 2011;
the importance-sampled partition function of guided cost learning, Finn et al. 2016).

The MaxEnt trajectory distribution ``p_theta(tau) ∝ exp(theta · f(tau)) prod_t P(s_t+1|s_t,a_t)``
(``f(tau) = sum_t gamma^t phi(s_t+1)``) has a partition function that no exact forward pass
can compute on continuous states. With background trajectories ``tau_j`` sampled by known
stochastic policies ``q`` (the dynamics cancel in the ratio), it is estimated by importance
sampling::

    Z(theta) ≈ (1/M) sum_j exp(theta · f(tau_j)) / q(tau_j),   q(tau) = prod_t q(a_t | s_t)

and the objective minimised is the negative demo log-likelihood

    L(theta) = -theta · mu_D + log Z(theta) + (l2/2) ||theta||^2
    grad L   = -mu_D + sum_j w_j f(tau_j) + l2 theta,   w = softmax(theta · f_j - log q_j)

Each background sample is weighted by the density of the policy that produced it, which keeps
the estimate unbiased for a mixture of samplers. ``ess`` (``1 / sum_j w_j^2``) tells how many
background trajectories effectively carry the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiebreak.irl.optim import Adam
from tiebreak.runners import serial_blas


@dataclass(frozen=True)
class SampledMaxEntResult:
    theta: np.ndarray
    """``[F]`` reward weights: ``r(s) = theta · phi(s)``."""
    loss: np.ndarray
    """``[iterations]`` importance-sampled negative log-likelihood."""
    grad_norm: np.ndarray
    """``[iterations]``."""
    ess: np.ndarray
    """``[iterations]`` effective sample size of the background weights."""
    feature_expectations: np.ndarray
    """``[F]`` ``mu_D``."""


@serial_blas()  # the same numbers on any number of threads (runners.serial_blas)
def sampled_maxent_irl(demo_features: np.ndarray, background_features: np.ndarray,
                       background_logq: np.ndarray | None = None, iterations: int = 300,
                       lr: float = 0.05, l2: float = 0.0,
                       theta0: np.ndarray | None = None) -> SampledMaxEntResult:
    """Args:
        demo_features: ``[N, F]`` discounted feature sums of the demonstrations.
        background_features: ``[M, F]`` the same for background trajectories.
        background_logq: ``[M]`` log-probability of each background trajectory's actions under
            the policy that sampled it (None: uniform, i.e. all equal).
        theta0: ``[F]`` starting weights (None: zero), e.g. the previous round's fit.
    """
    fD = np.asarray(demo_features, float)
    fB = np.asarray(background_features, float)
    if fD.ndim != 2 or fB.ndim != 2 or fD.shape[1] != fB.shape[1] or len(fD) == 0 or len(fB) == 0:
        raise ValueError(f"feature arrays must be [N, F] and [M, F] with N, M >= 1; got "
                         f"{fD.shape} and {fB.shape}")
    if not (np.isfinite(fD).all() and np.isfinite(fB).all()):
        raise ValueError("demonstration or background features contain NaN/inf")
    logq = np.zeros(len(fB)) if background_logq is None else np.asarray(background_logq, float)
    mu_D = fD.mean(0)
    theta = np.zeros(fD.shape[1]) if theta0 is None else np.array(theta0, float)
    opt = Adam(theta, lr)
    losses, norms, ess = (np.empty(iterations) for _ in range(3))
    for it in range(iterations):
        z = fB @ theta - logq
        zmax = z.max()
        w = np.exp(z - zmax)
        total = w.sum()
        w /= total
        log_z = zmax + np.log(total) - np.log(len(fB))
        g = w @ fB - mu_D + l2 * theta
        losses[it] = log_z - theta @ mu_D + 0.5 * l2 * theta @ theta
        norms[it] = np.sqrt(g @ g)
        ess[it] = 1.0 / (w @ w)
        opt.step(theta, g)
    return SampledMaxEntResult(theta, losses, norms, ess, mu_D)


@dataclass(frozen=True)
class SampledDeepResult:
    weights: dict[str, np.ndarray]
    """Network parameters as arrays (``w0, b0, w1, b1, ...``; see :func:`mlp_reward`)."""
    loss: np.ndarray
    grad_norm: np.ndarray
    ess: np.ndarray


def mlp_reward(weights: dict[str, np.ndarray], phi: np.ndarray) -> np.ndarray:
    """Numpy forward pass of the reward network: sigmoid hidden layers, linear output."""
    x = np.asarray(phi, float)
    n = len([k for k in weights if k.startswith("w")])
    for i in range(n):
        x = x @ weights[f"w{i}"].T + weights[f"b{i}"]
        if i < n - 1:
            x = 1.0 / (1.0 + np.exp(-x))
    return x[..., 0]


def sampled_deep_maxent_irl(demo_features: np.ndarray, demo_lengths: np.ndarray,
                            background_features: np.ndarray, background_lengths: np.ndarray,
                            background_logq: np.ndarray | None, gamma: float = 1.0,
                            hidden: tuple[int, ...] = (32,), iterations: int = 300,
                            lr: float = 0.01, weight_decay: float = 1e-4, seed: int = 0
                            ) -> SampledDeepResult:
    """Deep MaxEnt IRL (Wulfmeier et al. 2016) with the importance-sampled partition function
    above: ``R_theta(tau) = sum_{t<len} gamma^t g_theta(phi(s_t+1))`` replaces ``theta · f``,
    ``L = -mean_D R_theta + log mean_j exp(R_theta(tau_j)) / q(tau_j)``, minimised by Adam
    through autograd. Features are ``[N, T+1, F]`` per-step arrays."""
    import torch

    from tiebreak.irl.deep import make_network

    torch.set_num_threads(1)

    def discounted_mask(lengths: np.ndarray, T: int) -> torch.Tensor:
        w = (np.arange(T)[None, :] < lengths[:, None]) * gamma ** np.arange(T)[None, :]
        return torch.as_tensor(w, dtype=torch.float64)

    fD = torch.as_tensor(np.asarray(demo_features)[:, 1:], dtype=torch.float64)
    fB = torch.as_tensor(np.asarray(background_features)[:, 1:], dtype=torch.float64)
    wD = discounted_mask(np.asarray(demo_lengths), fD.shape[1])
    wB = discounted_mask(np.asarray(background_lengths), fB.shape[1])
    logq = torch.zeros(len(fB), dtype=torch.float64) if background_logq is None else \
        torch.as_tensor(background_logq, dtype=torch.float64)
    net = make_network(fD.shape[-1], hidden, seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    losses, norms, ess = (np.empty(iterations) for _ in range(3))
    for it in range(iterations):
        RD = (net(fD).squeeze(-1) * wD).sum(1)
        RB = (net(fB).squeeze(-1) * wB).sum(1)
        z = RB - logq
        loss = -RD.mean() + torch.logsumexp(z, 0) - np.log(len(fB))
        opt.zero_grad()
        loss.backward()
        norms[it] = float(torch.sqrt(sum((p.grad ** 2).sum() for p in net.parameters())))
        losses[it] = float(loss.detach())
        w = torch.softmax(z.detach(), 0)
        ess[it] = float(1.0 / (w @ w))
        opt.step()
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = {}
    for i, layer in enumerate(layers):
        weights[f"w{i}"] = layer.weight.detach().numpy().copy()
        weights[f"b{i}"] = layer.bias.detach().numpy().copy()
    return SampledDeepResult(weights, losses, norms, ess)
