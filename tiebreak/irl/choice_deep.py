"""Choice-model IRL with a network reward over the planner's lookahead steps (``irl=deep_choice``;
the conditional logit of :mod:`tiebreak.irl.choice` with the linear reward of hand-made
features replaced by a network of the observation (``irl.inputs``: highway-env's Kinematics
observation by default, or the raw observables), as deep MaxEnt IRL replaces linear MaxEnt,
Wulfmeier et al. 2016).

At each demonstrated decision ``m`` the planner simulates every candidate first action ``a`` on
``S`` noise samples for ``D`` decisions. With ``x_{m,a,s,d}`` the inputs after lookahead
decision ``d`` and ``w_{m,a,s,d}`` the weight of that step's reward in the return (discount,
the leaf's held steps, 0 after a crash:
:meth:`~tiebreak.learners.planner.LookaheadPlanner.candidate_steps`), a reward
``r(x) = g_psi(x) + theta · c(x, a)`` scores the candidate::

    score_m(a) = theta · Phi_m(a) + (1/S) sum_{s,d} w_{m,a,s,d} g_psi(x_{m,a,s,d})

(``Phi_m(a)``: the lookahead returns of the linear columns ``c``, the true reward and the
lane-change indicator), exactly the score the planner gives that reward on the same noise
(with one sample per candidate; with more, the planner gives the extra samples only to its
best candidates, so its scores of the others carry more noise, the same in expectation).
The demonstrator chooses ``P(a | m) ∝ exp(score_m(a))``; ``psi`` and ``theta`` minimise the
negative log-likelihood per demonstration with Adam, weight decay on the network's weights and
biases only (the
true reward's weight is the anchor, as ``irl=choice``'s is outside its penalty). The loss is
not convex in ``psi``: the network starts near zero (a scaled-down initialisation), so the fit
starts from the true-reward chooser and a preference is what the data add.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DeepChoiceResult:
    weights: dict[str, np.ndarray]
    """The network ``g_psi`` (``w0``, ``b0``, ..., sigmoid hidden layers, linear output; the
    layout :func:`tiebreak.irl.sampled.mlp_reward` evaluates)."""
    theta: np.ndarray
    """``[K]`` weights of the linear columns."""
    loss: np.ndarray
    """``[iterations]`` negative log-likelihood per demonstration (the weight decay acts in
    Adam's step, not in this objective)."""
    grad_norm: np.ndarray
    """``[iterations]`` the gradient's norm alongside ``loss``."""
    nll: float
    """Unpenalised negative log-likelihood per demonstration at the end."""
    accuracy: float
    """Fraction of the demonstrated decisions whose highest score is the action taken."""
    decisions: int
    """Decisions the fit used."""


def deep_choice_irl(phi: np.ndarray, inputs: np.ndarray, weight: np.ndarray,
                    chosen: np.ndarray, n_demos: int, hidden: tuple[int, ...] = (32,),
                    iterations: int = 300, lr: float = 0.01, weight_decay: float = 1e-3,
                    seed: int = 0) -> DeepChoiceResult:
    """Fit :mod:`this module's <tiebreak.irl.choice_deep>` model.

    ``phi`` ``[N, T, A, K]`` linear columns (NaN: not a candidate), ``inputs`` ``[N, T, A, S,
    D, F]`` network inputs of every lookahead step, ``weight`` ``[N, T, A, S, D]`` their weights
    in the return, ``chosen`` ``[N, T]`` (-1: past the end); ``n_demos`` demonstrations."""
    import torch

    from tiebreak.irl.deep import make_network

    torch.set_num_threads(1)
    made = np.asarray(chosen) >= 0
    ch = np.asarray(chosen)[made]
    P = np.asarray(phi, float)[made]  # [M, A, K]
    ok = np.isfinite(P).all(-1)  # [M, A]: the candidates
    if not ok[np.arange(len(ch)), ch].all():
        raise ValueError("a demonstrated action is not among the planner's candidates")
    X = np.nan_to_num(np.asarray(inputs, float)[made])  # [M, A, S, D, F]
    W = np.nan_to_num(np.asarray(weight, float)[made])  # [M, A, S, D]
    S = X.shape[2]
    tP = torch.as_tensor(np.where(ok[..., None], P, 0.0), dtype=torch.float64)
    tX, tW = (torch.as_tensor(a, dtype=torch.float64) for a in (X, W))
    mask = torch.as_tensor(ok)
    idx = torch.as_tensor(ch)
    net = make_network(X.shape[-1], tuple(hidden), seed)
    with torch.no_grad():  # start near the true-reward chooser: a near-zero network
        last = [m for m in net if isinstance(m, torch.nn.Linear)][-1]
        last.weight.mul_(1e-2)
        last.bias.zero_()
    theta = torch.zeros(P.shape[-1], dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        theta[0] = 1.0  # the true reward's column: a rational driver of the true reward
    opt = torch.optim.Adam([{"params": net.parameters(), "weight_decay": weight_decay},
                            {"params": [theta], "weight_decay": 0.0}], lr=lr)

    def scores() -> torch.Tensor:
        g = net(tX).squeeze(-1)  # [M, A, S, D]
        s = tP @ theta + (tW * g).sum((-1, -2)) / S
        return torch.where(mask, s, torch.tensor(-torch.inf, dtype=torch.float64))

    def nll(s: torch.Tensor) -> torch.Tensor:
        return (torch.logsumexp(s, -1) - s[torch.arange(len(idx)), idx]).sum() / n_demos

    losses, norms = np.empty(iterations), np.empty(iterations)
    for it in range(iterations):
        loss = nll(scores())
        opt.zero_grad()
        loss.backward()
        params = [*net.parameters(), theta]
        norms[it] = float(torch.sqrt(sum((p.grad ** 2).sum() for p in params)))
        losses[it] = float(loss.detach())
        opt.step()
    with torch.no_grad():
        s = scores()
        final = float(nll(s))
        accuracy = float((s.argmax(-1) == idx).double().mean())
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = {}
    for i, layer in enumerate(layers):
        weights[f"w{i}"] = layer.weight.detach().numpy().copy()
        weights[f"b{i}"] = layer.bias.detach().numpy().copy()
    return DeepChoiceResult(weights, theta.detach().numpy().copy(), losses, norms, final,
                            accuracy, int(len(ch)))
