"""A tiny Adam (Kingma & Ba 2015) for numpy gradients; IRL gradients come from exact passes or
importance sampling, not autograd, so torch's optimiser would only add overhead here."""

from __future__ import annotations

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
