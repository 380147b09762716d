"""A tiny Adam (Kingma & Ba 2015) for numpy gradients; IRL gradients come from exact passes or
importance sampling, not autograd, so torch's optimiser would only add overhead here."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


class Adam:
    def __init__(self, theta: np.ndarray, lr: float, b1: float = 0.9, b2: float = 0.999,
                 eps: float = 1e-8):
        self.lr, self.b1, self.b2, self.eps = lr, b1, b2, eps
        self.m, self.v, self.t = np.zeros_like(theta), np.zeros_like(theta), 0

    def step(self, theta: np.ndarray, grad: np.ndarray) -> None:
        """In-place descent step on ``theta``."""
        self.t += 1
        self.m = self.b1 * self.m + (1 - self.b1) * grad
        self.v = self.b2 * self.v + (1 - self.b2) * grad * grad
        m_hat = self.m / (1 - self.b1**self.t)
        v_hat = self.v / (1 - self.b2**self.t)
        theta -= self.lr * m_hat / (np.sqrt(v_hat) + self.eps)


def lbfgs_to_tolerance(f: Callable[[np.ndarray], tuple[float, np.ndarray]], theta: np.ndarray,
                       iterations: int, tol: float,
                       callback: Callable[[int], None] | None = None,
                       precondition: np.ndarray | None = None
                       ) -> tuple[np.ndarray, list[float], list[float]]:
    """scipy's L-BFGS-B on ``f(theta) -> (loss, gradient)`` from ``theta`` until the gradient
    norm is at most ``tol`` (or ``iterations`` steps, or no further decrease). The loss and
    gradient norm of every evaluated point are cached, so recording an iteration costs no extra
    evaluation. Returns the solution and the loss and gradient norm before each step and at
    the end (``callback(i)`` after step ``i``).

    ``precondition``: a symmetric positive definite ``[F, F]`` estimate of the Hessian ``B``
    (say, the exact one at a nearby point). L-BFGS then runs in ``u = C^T theta``
    (``B = C C^T``), where the loss's curvature is about the identity, so it needs a few
    steps where an ill-conditioned loss takes dozens; the tolerance still applies to the
    gradient in ``theta``."""
    from scipy.linalg import solve_triangular
    from scipy.optimize import minimize

    if precondition is not None:
        try:
            C = np.linalg.cholesky(np.asarray(precondition, float))
        except np.linalg.LinAlgError:
            C = None
    else:
        C = None
    cache: dict[bytes, tuple[float, float]] = {}

    def to_theta(u: np.ndarray) -> np.ndarray:
        return u if C is None else solve_triangular(C, u, trans="T", lower=True)

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        loss, g = f(to_theta(u))
        cache[u.tobytes()] = (float(loss), float(np.sqrt(g @ g)))
        return loss, (g if C is None else solve_triangular(C, g, lower=True))

    u0 = np.asarray(theta, float) if C is None else C.T @ np.asarray(theta, float)
    fun(u0)
    losses, norms = [cache[u0.tobytes()][0]], [cache[u0.tobytes()][1]]

    def cb(intermediate_result: Any) -> None:
        x = intermediate_result.x
        if x.tobytes() not in cache:
            fun(x)
        losses.append(cache[x.tobytes()][0])
        norms.append(cache[x.tobytes()][1])
        if callback is not None:
            callback(len(losses) - 2)
        if norms[-1] <= tol:
            raise StopIteration

    u = u0
    if norms[0] > tol and iterations > 0:
        u = minimize(fun, u0, jac=True, method="L-BFGS-B", callback=cb,
                     options={"maxiter": int(iterations), "ftol": 1e-15, "gtol": 1e-12,
                              "maxcor": 20}).x
    return np.asarray(to_theta(u), float), losses, norms
