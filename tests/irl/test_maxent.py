import numpy as np
import pytest

from tests.conftest import tiny_mdp
from tiebreak.demos.personas import Persona
from tiebreak.irl.kernels import soft_passes_numpy
from tiebreak.irl.maxent import maxent_irl, maxent_irl_mdp
from tiebreak.irl.soft_planner import SoftPlanner
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy


def few_features(m, F=6):
    """The grid's model with ``F`` dense features (a type-like reward space: Newton's method
    applies; the one-hot state features have more than ``NEWTON_MAX_FEATURES``)."""
    import dataclasses

    phi = np.random.default_rng(7).normal(size=(m.n_states, F))
    phi[m.sink] = 0.0
    return dataclasses.replace(m, features=phi)


def _dual(m, theta, mu_D, gamma, backend):
    plan = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, gamma, backend)
    v0, visits = plan(m.features @ theta)
    return v0 - theta @ mu_D, visits @ m.features - mu_D


@pytest.mark.parametrize("gamma", [1.0, 0.9, 0.5])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_gradient_matches_finite_differences(gamma, backend):
    m = tiny_mdp(2, S=6, A=3, H=7, F=4)
    rng = np.random.default_rng(0)
    theta = rng.normal(size=4)
    mu_D = rng.normal(size=4)
    _, grad = _dual(m, theta, mu_D, gamma, backend)
    eps = 1e-6
    fd = np.array([(_dual(m, theta + eps * e, mu_D, gamma, backend)[0]
                    - _dual(m, theta - eps * e, mu_D, gamma, backend)[0]) / (2 * eps)
                   for e in np.eye(4)])
    assert np.allclose(grad, fd, atol=1e-6)


def test_numba_matches_numpy(grid_mdp):
    r = np.random.default_rng(1).normal(size=grid_mdp.n_states)
    a = soft_passes_numpy(grid_mdp.transitions, r, grid_mdp.terminal, grid_mdp.start, 30, 0.95)
    b = SoftPlanner(grid_mdp.transitions, grid_mdp.terminal, grid_mdp.start, 30, 0.95)(r)
    assert np.isclose(a[0], b[0]) and np.allclose(a[1], b[1])


def test_vectorised_exponential_matches_libm():
    """The passes' own exponential (vectorised; libm's is scalar here) is within 1 ulp of
    numpy's over the whole range it meets, 1 exactly at 0, 0 at or below -700 (also for -inf
    and values whose 2^k would not be a normal float), on lengths that leave a vector tail."""
    from tiebreak.irl.vecmath import exp_nonpositive as _exp_nonpositive

    rng = np.random.default_rng(0)
    x = np.concatenate([-rng.exponential(3.0, 10_001), -rng.uniform(0, 800, 10_001),
                        [0.0, -0.0, -5e-324, -1e-9, -699.999, -700.0, -708.0, -709.0, -710.5,
                         -720.0, -745.0, -1e4, -1e300, -np.inf]])
    ref = np.where(x > -700, np.exp(x), 0.0)
    buf = np.empty_like(x)
    for n in (len(x), len(x) - 3, 1):
        y = x.copy()
        _exp_nonpositive(y, n, buf, buf.view(np.int64))
        assert np.all(np.abs(y[:n] - ref[:n]) <= np.spacing(ref[:n]))
        assert np.array_equal(y[n:], x[n:])  # nothing past n is touched
    y = x.copy()
    _exp_nonpositive(y, len(y), buf, buf.view(np.int64))
    assert np.all(y[x == 0] == 1.0) and np.all(y[x <= -700] == 0.0)
    assert not np.signbit(y).any()  # +0, not the -0 an unclamped 2^k would give below -708


def test_only_reachable_states_are_planned_and_nothing_else_changes(grid_mdp):
    """The numba passes skip ``(t, s)`` no episode can occupy; the soft policy everywhere an
    episode can be matches the dense reference's, and elsewhere it is left uniform."""
    m, H = grid_mdp, 30
    r = np.random.default_rng(2).normal(size=m.n_states)
    ref = np.empty((H, m.n_states, m.n_actions))
    soft_passes_numpy(m.transitions, r, m.terminal, m.start, H, 1.0, ref)
    plan = SoftPlanner(m.transitions, m.terminal, m.start, H, 1.0)
    plan(r)
    reach = plan.reach.astype(bool)
    assert reach[0].sum() == 1 and not reach[:3].all()  # one start: early steps are sparse
    live = reach & ~m.terminal[None, :]  # (the policy of an absorbing state is never used)
    assert np.allclose(plan.pi[live], ref[live])
    assert np.all(plan.pi[~reach] == 1.0 / m.n_actions)


@pytest.mark.parametrize("optimizer", ["lbfgs", "newton"])
def test_folds_fitted_in_threads_choose_the_same_penalty(grid_mdp, monkeypatch, optimizer):
    """Cross-validation folds fitted on several threads give the same scores, penalty and
    weights as one after the other."""
    import tiebreak.irl.crossval as crossval

    monkeypatch.setattr(crossval, "THREADS_FROM", 0)  # threads on the small grid too
    m = few_features(grid_mdp) if optimizer == "newton" else grid_mdp
    demos = Persona("expert", 5.0, ()).demonstrate(m, m.rewards, 12, seed=3)
    kw = dict(iterations=200, tol=1e-4, optimizer=optimizer, l2=None,
              l2_grid=[1.0, 0.1, 0.01], folds=4)
    one, three = (maxent_irl_mdp(m, demos, 1.0, workers=w, **kw) for w in (1, 3))
    assert one.l2_scores and one.l2_scores == three.l2_scores and one.l2 == three.l2
    assert np.array_equal(one.theta, three.theta)


@pytest.mark.parametrize("optimizer", ["lbfgs", "newton"])
def test_a_demonstration_the_model_cannot_produce_is_scored_as_before(optimizer):
    """Demonstrations from a dataset may start where the model's start distribution does not:
    their steps are planned too, so held-out scores equal the full passes' (the dense
    reference, which plans every state)."""
    S, A, H = 6, 2, 8
    P = np.zeros((S, A, S))
    for s in range(S):
        P[s, 0, max(s - 1, 0)] = 1.0
        P[s, 1, min(s + 1, S - 1)] = 1.0
    start = np.eye(S)[0]
    states = np.tile(np.minimum(np.arange(H + 1) + 2, S - 1), (6, 1))  # they start in state 2
    actions = np.ones((6, H), dtype=int)
    kw = dict(iterations=200, tol=1e-6, optimizer=optimizer, l2=None, l2_grid=[1.0, 0.1, 0.01],
              folds=3)
    fast, ref = (maxent_irl(P, np.eye(S), start, H, 1.0, states, actions, backend=b, **kw)
                 for b in ("numba", "numpy"))
    assert fast.l2 == ref.l2
    assert all(np.isclose(fast.l2_scores[k], ref.l2_scores[k]) for k in ref.l2_scores)


@pytest.mark.parametrize("optimizer", ["lbfgs", "newton"])
def test_a_failing_fold_stops_the_others_at_their_next_pass(grid_mdp, monkeypatch, optimizer):
    """An error (or Ctrl-C) in one fold thread reaches the caller at once; the other folds are
    abandoned at their next pass instead of running to the end."""
    import tiebreak.irl.crossval as crossval
    import tiebreak.irl.maxent as M

    monkeypatch.setattr(crossval, "THREADS_FROM", 0)
    m = few_features(grid_mdp) if optimizer == "newton" else grid_mdp
    demos = Persona("expert", 5.0, ()).demonstrate(m, m.rewards, 12, seed=3)
    calls, real = [], M.SoftPlanner.__call__

    def flaky(self, r):
        calls.append(1)
        if len(calls) == 5:
            raise RuntimeError("fold failed")
        return real(self, r)

    monkeypatch.setattr(M.SoftPlanner, "__call__", flaky)
    with pytest.raises(RuntimeError, match="fold failed"):
        maxent_irl_mdp(m, demos, 1.0, iterations=200, tol=1e-4, optimizer=optimizer, l2=None,
                       l2_grid=[1.0, 0.1, 0.01], folds=4, workers=2)
    done = len(calls)
    monkeypatch.setattr(M.SoftPlanner, "__call__", real)
    full = []
    monkeypatch.setattr(M.SoftPlanner, "__call__", lambda self, r: (full.append(1),
                                                                     real(self, r))[1])
    maxent_irl_mdp(m, demos, 1.0, iterations=200, tol=1e-4, optimizer=optimizer, l2=None,
                   l2_grid=[1.0, 0.1, 0.01], folds=4, workers=2)
    assert done < len(full) / 2


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_hessian_is_the_jacobian_of_the_feature_counts(gamma):
    """The exact Hessian (one sweep over the soft policy: the covariance of the actions' future
    feature counts) is symmetric positive semi-definite, agrees with central differences of
    ``E[mu]`` along random directions, and with the numpy reference's forward differences."""
    import tiebreak.irl.maxent as M

    m = tiny_mdp(3, S=7, A=3, H=6, F=4)
    plan = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, gamma)
    rng = np.random.default_rng(0)
    theta = rng.normal(size=4)
    mu = lambda th: m.features.T @ plan(m.features @ th)[1]  # noqa: E731
    J = M._hessian(plan, m.features, theta, mu(theta))
    assert np.allclose(J, J.T) and np.linalg.eigvalsh(J).min() > -1e-10
    for u in rng.normal(size=(3, 4)):
        central = (mu(theta + 1e-5 * u) - mu(theta - 1e-5 * u)) / 2e-5
        assert np.allclose(J @ u, central, atol=1e-8)
    ref = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, gamma, "numpy")
    fd = M._hessian(ref, m.features, theta, m.features.T @ ref(m.features @ theta)[1])
    assert np.allclose(J, fd, atol=1e-5)


def test_hessian_on_a_grid_with_unreachable_states_and_sparse_features(grid_mdp):
    """The exact Hessian where the backward sweep skips unreachable ``(t, s)`` and absorbing
    states, from sparse features: central differences of ``E[mu]`` agree."""
    from scipy.sparse import csr_array

    import tiebreak.irl.maxent as M

    m = few_features(grid_mdp, F=4)
    phi = csr_array(np.where(np.abs(m.features) > 0.8, m.features, 0.0))
    plan = SoftPlanner(m.transitions, m.terminal, m.start, 12, 0.95)
    assert not plan.reach[:3].all()  # some (t, s) are skipped
    theta = np.random.default_rng(1).normal(size=4)
    mu = lambda th: phi.T @ plan(phi @ th)[1]  # noqa: E731
    J = M._hessian(plan, phi, theta, mu(theta))
    central = np.array([(mu(theta + 1e-5 * u) - mu(theta - 1e-5 * u)) / 2e-5
                        for u in np.eye(4)]).T
    assert np.allclose(J, central, atol=1e-7)


@pytest.mark.parametrize("scale", [1.0, 0.6])
def test_newton_reaches_the_lbfgs_optimum(scale):
    """Newton's method (Hessian from passes, BFGS-updated) and L-BFGS minimise the same
    regularised dual, with a prior centre and a negative-evidence scale too."""
    import tiebreak.irl.maxent as M

    m = tiny_mdp(4, S=8, A=3, H=7, F=5)
    plan = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, 1.0)
    rng = np.random.default_rng(1)
    mu, centre = rng.normal(size=5), rng.normal(size=5)
    newton = M._fit_newton(plan, m.features, mu, 0.1, np.zeros(5), 100, 1e-9, centre, scale)
    lbfgs = M._fit_lbfgs(plan, m.features, mu, 0.1, np.zeros(5), 500, 1e-9, centre, scale)
    assert newton.norms[-1] <= 1e-9 and np.allclose(newton.theta, lbfgs.theta, atol=1e-7)
    # the last pass is at the returned weights: the planner's policy is theirs
    ref = np.empty_like(plan.pi)
    soft_passes_numpy(m.transitions, m.features @ newton.theta, m.terminal, m.start,
                      m.horizon, 1.0, ref)
    live = plan.reach.astype(bool) & ~m.terminal[None, :]
    assert np.allclose(plan.pi[live], ref[live])


def test_newton_cross_validation_scores_exact_fits(grid_mdp):
    """The Newton path (full fits shared by their folds, each fold solved from one Newton step
    away) gives the scores and the choice of exact per-fold L-BFGS fits, and its final weights
    are the fit at the chosen penalty."""
    m = few_features(grid_mdp)
    demos = Persona("expert", 5.0, ()).demonstrate(m, m.rewards, 15, seed=4)
    kw = dict(iterations=500, tol=1e-7, l2=None, l2_grid=[1.0, 0.1, 0.01, 0.001], folds=5)
    newton, lbfgs = (maxent_irl_mdp(m, demos, 1.0, optimizer=o, **kw)
                     for o in ("newton", "lbfgs"))
    # (L-BFGS's final fit may stop a little above 1e-7, here at 1.38e-7: its last steps lower
    # the loss by less than its rounding (1 ulp of 39.4 is 7e-15), so scipy's line search stops;
    # Newton's rule for that flat region goes on. Weights and scores are still compared tightly)
    assert newton.l2 == lbfgs.l2 and newton.converged and lbfgs.grad_norm[-1] <= 1e-6
    for lam, v in lbfgs.l2_scores.items():
        assert np.isclose(newton.l2_scores[lam], v, atol=1e-6)
    assert np.allclose(newton.theta, lbfgs.theta, atol=1e-5)


def test_newton_with_many_features_is_lbfgs():
    """Above ``NEWTON_MAX_FEATURES`` (one-hot state features of a large map) the Hessian
    would cost too many passes: ``newton`` runs L-BFGS, with identical results."""
    import tiebreak.irl.maxent as M

    m = tiny_mdp(5, S=8, A=3, H=6, F=M.NEWTON_MAX_FEATURES + 1)
    demos = Persona("expert", 5.0, ()).demonstrate(m, m.rewards, 6, seed=0)
    kw = dict(iterations=100, tol=1e-5, l2=None, l2_grid=[1.0, 0.1], folds=3)
    a, b = (maxent_irl_mdp(m, demos, 1.0, optimizer=o, **kw) for o in ("newton", "lbfgs"))
    assert a.l2_scores == b.l2_scores and np.array_equal(a.theta, b.theta)


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_recovers_a_known_reward(grid_mdp, grid_env, gamma):
    """Demonstrations of a soft-optimal expert: the user policy has EVD near 0."""
    m = grid_mdp
    expert = Persona("expert", 20.0, (), gamma=gamma)
    demos = expert.demonstrate(m, m.rewards, 200, seed=0)
    res = maxent_irl_mdp(m, demos, gamma, iterations=300, lr=0.1)
    assert res.grad_norm[-1] < res.grad_norm[0]
    assert np.isfinite(res.rewards).all()
    _, Qu = finite_horizon_vi(m, res.rewards, gamma)
    _, Qo = finite_horizon_vi(m, gamma=gamma)
    evd = expected_return(m, greedy_policy(Qo), gamma=gamma) - expected_return(
        m, greedy_policy(Qu), gamma=gamma)
    assert evd < 0.15


def test_array_api_on_a_generic_mdp():
    """The documented API on plain arrays: a chain MDP where the expert walks right."""
    S, A, H = 6, 2, 8
    P = np.zeros((S, A, S))
    for s in range(S):
        P[s, 0, max(s - 1, 0)] = 1.0
        P[s, 1, min(s + 1, S - 1)] = 1.0
    features = np.eye(S)
    start = np.eye(S)[0]
    states = np.tile(np.minimum(np.arange(H + 1), S - 1), (10, 1))
    actions = np.ones((10, H), dtype=int)
    res = maxent_irl(P, features, start, H, 1.0, states, actions, iterations=200, lr=0.1)
    assert res.rewards.argmax() == S - 1
    assert res.loss[-1] < res.loss[0]


def test_rejects_bad_demos(grid_mdp):
    states = np.zeros((2, 31), dtype=int)
    actions = np.full((2, 30), 9)
    with pytest.raises(ValueError, match="actions out of range"):
        maxent_irl(grid_mdp.transitions, grid_mdp.features, grid_mdp.start, 30, 1.0,
                   states, actions, np.array([30, 30]))
    with pytest.raises(ValueError, match="empty"):
        maxent_irl(grid_mdp.transitions, grid_mdp.features, grid_mdp.start, 30, 1.0,
                   states[:0], actions[:0], np.array([], dtype=int))
