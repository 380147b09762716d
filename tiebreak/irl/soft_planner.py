"""The soft planner: MaxEnt IRL's backward and forward passes for many rewards on fixed
dynamics, with its buffers reused (one planner per thread)."""

from __future__ import annotations

import copy
import threading
from typing import Any

import numpy as np
from scipy.sparse import issparse

from tiebreak.irl.crossval import Abandoned
from tiebreak.irl.kernels import (
    hessian_sparse,
    reachable,
    soft_passes_numpy,
    soft_passes_sparse,
    successor_lists,
)
from tiebreak.mdp import SparseTransitions
from tiebreak.trajectories import Episodes


class SoftPlanner:
    """Evaluates ``(p0 · V_0, visitation)`` for many rewards on fixed dynamics, reusing buffers."""

    def __init__(self, P: np.ndarray | SparseTransitions, absorbing: np.ndarray,
                 p0: np.ndarray, H: int, gamma: float, backend: str = "auto"):
        self.P, self.absorbing, self.p0 = P, np.asarray(absorbing, bool), np.asarray(p0, float)
        self.H, self.gamma = int(H), float(gamma)
        self.backend = "numba" if backend == "auto" else backend
        S, A, _ = P.shape
        if self.backend == "numpy" and isinstance(P, SparseTransitions):
            self.P = P.toarray()  # the dense reference
        self.pi = np.full((self.H, S, A), 1.0 / A)
        """``[H, S, A]`` soft policy of the last call (the MaxEnt model's ``pi_t(a|s)``; with
        numba, uniform where state ``s`` cannot be occupied at step ``t``)."""
        if self.backend == "numba":
            self.nxt, self.prob = successor_lists(P)
            self.reach = np.zeros((self.H, S), np.uint8)
            self.reach[0, self.p0 > 0] = 1
            reachable(self.nxt, self.prob, self.absorbing, self.reach)
            self.V, self.D, self.Dn, self.visits = (np.empty(S) for _ in range(4))
        self.stop: threading.Event | None = None
        """Set by another thread to abandon this planner's work (the next call raises)."""
        self.passes = 0
        """Calls so far (each a backward and a forward pass)."""
        self.hessians = 0
        """Exact Hessians computed so far (:meth:`hessian`)."""
        self._hbuf: tuple[np.ndarray, ...] | None = None

    def cover(self, *episodes: Episodes | None) -> None:
        """Also plan every demonstrated ``(t, s)`` and what can follow it, so that a
        demonstration the model could not produce (a dataset's) is scored under the fitted
        policy rather than the uniform one the passes leave elsewhere."""
        if self.backend != "numba":
            return
        marked = False
        for eps in episodes:
            if eps is None or not len(eps):
                continue
            step = eps.step_mask()[:, : self.H]
            t = np.broadcast_to(np.arange(step.shape[1]), step.shape)[step]
            new = eps.states[:, : step.shape[1]][step]
            marked |= not self.reach[t, new].all()
            self.reach[t, new] = 1
        if marked:
            reachable(self.nxt, self.prob, self.absorbing, self.reach)

    def clone(self) -> SoftPlanner:
        """The same dynamics (shared, read-only) with buffers of its own, for another thread."""
        c = copy.copy(self)
        c.pi = np.full_like(self.pi, 1.0 / self.pi.shape[2])
        c.passes, c.hessians, c._hbuf = 0, 0, None
        if self.backend == "numba":
            c.V, c.D, c.Dn, c.visits = (np.empty_like(self.V) for _ in range(4))
        return c

    def hessian(self, phi: Any) -> np.ndarray:
        """``[F, F]`` exact Jacobian of ``E[mu]`` at the reward of the *last call* (numba
        backend; :func:`hessian_sparse`): about three passes' time at five features, growing
        with ``F^2`` (counted in :attr:`hessians`, not in :attr:`passes`)."""
        if self.stop is not None and self.stop.is_set():
            raise Abandoned
        S, A = self.pi.shape[1:]
        dense = np.ascontiguousarray(phi.toarray() if issparse(phi) else phi, dtype=float)
        F = dense.shape[1]
        if self._hbuf is None or self._hbuf[1].shape[1] != F:
            self._hbuf = (np.empty((self.H, S)), np.empty((S, F)), np.empty((S, F)),
                          np.empty((A, F)))
        self.hessians += 1
        return hessian_sparse(self.nxt, self.prob, dense, self.absorbing, self.p0, self.H,
                               self.gamma, self.reach, self.pi, *self._hbuf,
                               np.empty((F, F)))

    def __call__(self, r: np.ndarray) -> tuple[float, np.ndarray]:
        if self.stop is not None and self.stop.is_set():
            raise Abandoned
        self.passes += 1
        if self.backend == "numpy":
            return soft_passes_numpy(self.P, r, self.absorbing, self.p0, self.H, self.gamma,
                                     self.pi)
        v0 = soft_passes_sparse(self.nxt, self.prob, np.ascontiguousarray(r, dtype=float),
                                 self.absorbing, self.p0, self.H, self.gamma, self.reach,
                                 self.pi, self.V, self.D, self.Dn, self.visits)
        return float(v0), self.visits.copy()
