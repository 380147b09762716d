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


def sampled_maxent_irl(demo_features: np.ndarray, background_features: np.ndarray,
                       background_logq: np.ndarray | None = None, iterations: int = 300,
                       lr: float = 0.05, l2: float = 0.0) -> SampledMaxEntResult:
    """Args:
        demo_features: ``[N, F]`` discounted feature sums of the demonstrations.
        background_features: ``[M, F]`` the same for background trajectories.
        background_logq: ``[M]`` log-probability of each background trajectory's actions under
            the policy that sampled it (None: uniform, i.e. all equal).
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
    theta = np.zeros(fD.shape[1])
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
