import numpy as np
import pytest

from tests.conftest import tiny_mdp
from tiebreak.demos.personas import Persona
from tiebreak.irl.boltzmann import BoltzmannModel, _steps, boltzmann_irl_mdp
from tiebreak.irl.linear import demo_log_likelihood
from tiebreak.irl.soft_planner import SoftPlanner
from tiebreak.mdp import boltzmann_policy, expected_return, finite_horizon_vi, greedy_policy


def _nll(model, m, theta, demos):
    return model.nll(m.features @ theta, _steps(demos, m.horizon))


@pytest.mark.parametrize("gamma", [1.0, 0.9])
@pytest.mark.parametrize("tau", [1.0, 0.05])
def test_gradient_matches_finite_differences(gamma, tau):
    m = tiny_mdp(2, S=6, A=3, H=7, F=4)
    demos = Persona("x", 2.0, ()).demonstrate(m, m.rewards, 30, seed=1)
    model = BoltzmannModel(m, gamma, tau, demos)
    theta = np.random.default_rng(0).normal(size=4)
    _, rbar = _nll(model, m, theta, demos)
    grad = m.features.T @ rbar
    h = 1e-6
    num = np.array([(_nll(model, m, theta + e, demos)[0] - _nll(model, m, theta - e, demos)[0])
                    / (2 * h) for e in np.eye(4) * h])
    np.testing.assert_allclose(grad, num, atol=1e-7)
    assert np.abs(grad).max() > 1e-3  # (a real gradient, not a zero one)


def test_small_temperature_is_the_boltzmann_rational_likelihood_and_one_is_maxent():
    """tau -> 0: the likelihood of pi ∝ exp Q* (hard backward induction) the personas act by;
    tau = 1: MaxEnt IRL's soft policy."""
    m = tiny_mdp(3, S=6, A=3, H=7)
    demos = Persona("x", 2.0, ()).demonstrate(m, m.rewards, 30, seed=1)
    r = 2.0 * m.rewards
    step = demos.step_mask()
    t = np.broadcast_to(np.arange(step.shape[1]), step.shape)
    s, a = np.where(step, demos.states[:, :-1], 0), np.where(step, demos.actions, 0)

    hard = BoltzmannModel(m, 1.0, 1e-4, demos).nll(r, _steps(demos, m.horizon))[0]
    pi = boltzmann_policy(finite_horizon_vi(m, r)[1], 1.0)
    expected = -np.where(step, np.log(pi[t, s, a]), 0.0).sum(1).mean()
    assert hard == pytest.approx(expected, rel=1e-9)

    soft = BoltzmannModel(m, 1.0, 1.0, demos).nll(r, _steps(demos, m.horizon))[0]
    plan = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, 1.0, "numpy")
    plan(r)
    assert soft == pytest.approx(-demo_log_likelihood(plan.pi, demos), rel=1e-9)


def assert_walk(scores: dict[float, float], grid, chosen: float) -> None:
    """The penalty walk scored a prefix of the grid (strongest first), chose its best, and
    stopped at the grid's end or at the first penalty scoring lower than the one before."""
    walked = list(scores)
    assert walked == sorted(grid, reverse=True)[:len(walked)]
    assert chosen == max(walked, key=lambda lam: (round(scores[lam], 9), lam))
    if len(walked) < len(grid):
        assert scores[walked[-1]] < scores[walked[-2]]


def test_recovers_a_boltzmann_rational_demonstrator(grid_mdp):
    """On the thesis grid (one-hot state features) the hard planner for the recovered reward
    is near the true optimum, and the fit reports its penalty, scores and convergence."""
    m = grid_mdp
    demos = Persona("expert", 10.0, ()).demonstrate(m, m.rewards, 40, seed=0)
    res = boltzmann_irl_mdp(m, demos, 1.0, tol=1e-4)
    assert res.converged and res.grad_norm[-1] <= 1e-4
    assert res.l2 in res.l2_scores and res.passes > 0
    assert_walk(res.l2_scores, (1.0, 0.1, 0.01, 0.001, 1e-4, 1e-5, 1e-6), res.l2)
    _, Qu = finite_horizon_vi(m, res.rewards)
    _, Qo = finite_horizon_vi(m)
    evd = expected_return(m, greedy_policy(Qo)) - expected_return(m, greedy_policy(Qu))
    assert evd < 0.4
    assert res.rewards[m.sink] == 0.0


def test_rejects_a_non_positive_temperature(grid_mdp):
    demos = Persona("x", 2.0, ()).demonstrate(grid_mdp, grid_mdp.rewards, 3, seed=0)
    with pytest.raises(ValueError, match="tau"):
        boltzmann_irl_mdp(grid_mdp, demos, 1.0, tau=0.0)


def test_no_termination_bias_at_a_long_horizon():
    """A bomb inside a walled pocket, the goal behind it, and a horizon of 80 for a 15-step
    route: MaxEnt IRL's entropy credit pushes the live rewards down and its hard planner loses
    over a point of true return; the Boltzmann-rational fit's planner is the optimum."""
    from tiebreak.envs.grid import GridGameEnv
    from tiebreak.irl.maxent import maxent_irl_mdp

    m = GridGameEnv({
        "map": ["S . . . . . . .", ". W W W W W W .", ". W B . . . W .", ". W . W W . W .",
                ". . . W G . . ."],
        "horizon": 80, "step_penalty": -0.3, "slip": 0.2, "features": "state",
        "legend": {".": {}, "S": {"start": True}, "G": {"reward": 20.0, "terminal": True},
                   "B": {"reward": -3.0, "terminal": True}, "W": {"wall": True}},
    }).tabular_model()
    demos = Persona("careful", 10.0, ()).demonstrate(m, m.rewards, 20, seed=0)
    optimum = expected_return(m, greedy_policy(finite_horizon_vi(m)[1]))

    def planner_value(res):
        return expected_return(m, greedy_policy(finite_horizon_vi(m, res.rewards)[1]))

    grid = dict(l2=None, l2_grid=[1.0, 0.1, 0.01, 0.001], folds=5, iterations=1000, tol=1e-4)
    boltzmann = boltzmann_irl_mdp(m, demos, 1.0, **grid)
    maxent = maxent_irl_mdp(m, demos, 1.0, optimizer="lbfgs", **grid)
    assert boltzmann.converged and maxent.converged
    assert planner_value(boltzmann) > optimum - 0.05
    assert planner_value(maxent) < optimum - 1.0


def test_folds_on_threads_choose_the_same_penalty(grid_mdp, monkeypatch):
    import tiebreak.irl.crossval as crossval

    demos = Persona("x", 5.0, ()).demonstrate(grid_mdp, grid_mdp.rewards, 10, seed=3)
    one = boltzmann_irl_mdp(grid_mdp, demos, 1.0, workers=1)
    monkeypatch.setattr(crossval, "THREADS_FROM", 0)
    two = boltzmann_irl_mdp(grid_mdp, demos, 1.0, workers=2)
    assert one.l2 == two.l2 and one.l2_scores == two.l2_scores
    np.testing.assert_array_equal(one.theta, two.theta)


def test_the_pipeline_runs_it_from_the_real_config(tmp_path):
    """``irl=boltzmann`` composes, converges with a chosen penalty on every persona of the
    thesis grid and gives the thesis's verdicts for the goal-only and bomb-loving users."""
    from tiebreak import pipeline
    from tiebreak.api import compose

    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false", "irl=boltzmann",
                   "irl.iterations=1000"])  # (the smoke scale caps the steps at 60)
    assert cfg.irl.name == "boltzmann" and cfg.irl.user_policy == "greedy"
    res = pipeline.run(cfg).summary
    irl = pipeline.STAGES["irl"](cfg).summary  # (reused from the store)
    for name in ("goal_only", "bomb", "detour"):
        s = irl[name]
        assert s["converged"] and s["final_grad_norm"] <= cfg.irl.tolerance
        assert s["l2"] in cfg.irl.l2_grid and s["passes"] > s["iterations"] > 0
        assert_walk({float(k): v for k, v in s["l2_heldout_loglik"].items()},
                    cfg.irl.l2_grid, s["l2"])
    assert res["personas"]["goal_only"]["verdict"] == "acceptable"
    assert res["personas"]["bomb"]["verdict"] == "unacceptable"
    assert not res["warnings"]


def test_the_termination_bias_is_warned_about_and_removed(tmp_path):
    """A generated 14x14 map with the 5x5 grid's step cost (-0.3 a step) and one-hot state
    features: MaxEnt IRL's hard planner for the true-reward persona ends on a bomb in almost
    every episode, which its demonstrations never do, and the run says so; with the
    Boltzmann-rational fit the same persona is acceptable and nothing is warned about."""
    from tiebreak import pipeline
    from tiebreak.api import compose

    base = [f"artifacts.root={tmp_path}", "plots=false", "env=generated",
            "env.generate.rows=14", "env.step_penalty=-0.3", "env.legend.G.reward=36",
            "env.features=state", "~personas.bomb_lover", "~personas.lava_edge",
            "rollout.n=2000"]
    maxent = pipeline.run(compose([*base, "irl=maxent", "irl.user_policy=greedy"])).summary
    careful = maxent["personas"]["careful"]
    assert careful["verdict"] == "unacceptable" and careful["failure_rate"] > 0.9
    assert careful["fidelity"]["far"] == "riskier"
    assert careful["fidelity"]["failure"]["gap"] == "higher"
    assert careful["demos"]["failure_rate"] == 0.0
    assert len(maxent["warnings"]) == 1 and maxent["warnings"][0].startswith(
        "careful: its user policy is riskier than its demonstrations")
    assert "failing in 100% of its episodes against 0% [0.00, 0.17]" in maxent["warnings"][0]
    boltzmann = pipeline.run(compose([*base, "irl=boltzmann"])).summary
    careful = boltzmann["personas"]["careful"]
    assert careful["verdict"] == "acceptable"
    # the planner is safer than the noisy demonstrator; the fitted model's own stochastic
    # policy reproduces the demonstrations' rates, so the gap is noise: recorded, not warned
    fid = careful["fidelity"]
    assert fid["model"]["explains"] and (fid["far"] is None or fid["noise"])
    assert boltzmann["warnings"] == []


def test_the_anchor_is_outside_the_penalty_and_estimates_the_rationality(grid_mdp):
    """With the true reward as an unpenalised feature, a strong penalty leaves a true-reward
    demonstrator's reward as ``beta x r_true``: the anchor's weight near its rationality, the
    one-hot deviations near 0, and the planner for it the optimum."""
    m = grid_mdp
    demos = Persona("careful", 10.0, ()).demonstrate(m, m.rewards, 40, seed=0)
    res = boltzmann_irl_mdp(m, demos, 1.0, anchor=m.rewards, l2=1.0)
    assert res.converged and res.theta.shape == (m.features.shape[1] + 1,)
    assert 7.0 < res.theta[-1] < 13.0
    assert np.abs(res.theta[:-1]).max() < 0.2 * res.theta[-1]
    assert res.rewards[m.sink] == 0.0
    optimum = expected_return(m, greedy_policy(finite_horizon_vi(m)[1]))
    user = expected_return(m, greedy_policy(finite_horizon_vi(m, res.rewards)[1]))
    assert user == pytest.approx(optimum, abs=1e-6)
    free = boltzmann_irl_mdp(m, demos, 1.0, l2=1.0)  # the same penalty on every weight
    assert np.abs(free.theta).max() < res.theta[-1]


def test_the_adjoints_flush_leaves_the_gradient_unchanged(tmp_path):
    """The relative flush drops adjoints far below the gradient's scale, within its budget:
    on a slippery 16x16 map (H = 64) it drops some, and the gradient agrees with the sweep
    that only flushes subnormals to within H x 1e-12 of the injected mass."""
    from tiebreak.api import compose
    from tiebreak.irl.boltzmann import FLUSH, FLUSH_BUDGET
    from tiebreak.pipeline.context import Context

    m = Context(compose(["env=generated", "env.generate.rows=16", "env.horizon=64",
                         f"artifacts.root={tmp_path}"])).task.mdp
    demos = Persona("x", 5.0, ()).demonstrate(m, m.rewards, 20, seed=3)
    model = BoltzmannModel(m, 1.0, 0.01, demos)
    st = _steps(demos, m.horizon)
    r = np.asarray(m.rewards, float) * 3.0
    v, flushed = model.nll(r, st)
    assert model.dropped > 0.0  # (the flush acted)
    model.flush = 0.0
    w, full = model.nll(r, st)
    assert v == w and model.dropped == 0.0
    mass = 2.0 * st.w.sum()  # an upper end of the injected sum of |G|
    bound = m.horizon * FLUSH_BUDGET * FLUSH * mass
    assert np.abs(flushed - full).sum() <= bound


def test_dense_one_hot_features_fit_as_their_sparse_form(grid_mdp):
    """A dense, mostly-zero feature matrix (a toy-text model's one-hot) is multiplied as CSR:
    the same fit as the sparse matrix itself."""
    import dataclasses

    from scipy.sparse import csr_array

    onehot = np.eye(grid_mdp.n_states)
    dense = dataclasses.replace(grid_mdp, features=onehot)
    sparse = dataclasses.replace(grid_mdp, features=csr_array(onehot))
    demos = Persona("x", 5.0, ()).demonstrate(grid_mdp, grid_mdp.rewards, 10, seed=4)
    a = boltzmann_irl_mdp(dense, demos, 1.0, l2=0.1)
    b = boltzmann_irl_mdp(sparse, demos, 1.0, l2=0.1)
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-9, atol=1e-9)


def test_the_criterions_hessian_is_the_losss_second_derivative():
    """``_hessian`` (forward differences of the exact gradient) against central differences
    of the loss itself."""
    from tiebreak.irl.boltzmann import _hessian

    m = tiny_mdp(4, S=6, A=3, H=7, F=3)
    demos = Persona("x", 2.0, ()).demonstrate(m, m.rewards, 30, seed=2)
    model, st = BoltzmannModel(m, 1.0, 0.05, demos), _steps(demos, m.horizon)
    theta = np.random.default_rng(1).normal(size=3)
    g0 = m.features.T @ model.nll(m.features @ theta, st)[1]
    H = _hessian(model, m.features, st, theta, g0)

    def loss(th):
        return model.nll(m.features @ th, st, grad=False)[0]

    h, E = 1e-4, np.eye(3) * 1e-4
    num = np.array([[(loss(theta + E[i] + E[j]) - loss(theta + E[i] - E[j])
                      - loss(theta - E[i] + E[j]) + loss(theta - E[i] - E[j])) / (4 * h * h)
                     for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(H, num, rtol=1e-3, atol=1e-5)
    np.testing.assert_array_equal(H, H.T)


def test_the_information_criterion_selects_for_few_features_and_cv_for_many():
    """``selection=auto``: an information criterion up to IC_MAX_FEATURES weights (one fit
    per penalty, and that fit is the final one), cross-validation above; the criterion's
    scores are held-out log-likelihoods per demonstration like the folds'."""
    from tiebreak.irl import boltzmann as b

    m = tiny_mdp(5, S=8, A=3, H=8, F=4)
    demos = Persona("x", 3.0, ()).demonstrate(m, m.rewards, 30, seed=4)
    ic = boltzmann_irl_mdp(m, demos, 1.0, tol=1e-6)
    cv = boltzmann_irl_mdp(m, demos, 1.0, tol=1e-6, selection="cv")
    assert ic.converged and cv.converged and ic.l2 in ic.l2_scores
    assert ic.iterations > 0 and ic.grad_norm[-1] <= 1e-6
    # both estimate the same held-out likelihood: close where both scored a penalty
    common = set(ic.l2_scores) & set(cv.l2_scores)
    assert common and all(abs(ic.l2_scores[k] - cv.l2_scores[k]) < 0.5 for k in common)
    # the chosen fit is the penalised optimum at its penalty
    fixed = boltzmann_irl_mdp(m, demos, 1.0, tol=1e-6, l2=ic.l2)
    np.testing.assert_allclose(ic.rewards, fixed.rewards, atol=1e-3)
    with pytest.raises(ValueError, match="selection='aic'"):
        boltzmann_irl_mdp(m, demos, 1.0, selection="aic")
    b.IC_MAX_FEATURES, keep = 3, b.IC_MAX_FEATURES  # 4 features: now "many"
    try:
        auto = boltzmann_irl_mdp(m, demos, 1.0, tol=1e-6)
    finally:
        b.IC_MAX_FEATURES = keep
    assert auto.l2_scores == cv.l2_scores


def test_personas_fit_on_threads_as_they_fit_one_by_one(tmp_path):
    """Boltzmann-rational fits that run on one thread each (the information criterion, or a
    given penalty) are spread over ``runner.workers`` threads, one persona each: the same
    arrays as one by one; a failing fit stops the others and its error reaches the caller."""
    from tiebreak.api import compose
    from tiebreak.pipeline import Context

    def fits(workers):
        cfg = compose(["env=generated", "env.generate.rows=9", f"artifacts.root={tmp_path}",
                       "plots=false", f"runner.workers={workers}", "demos.n=8"])
        from tiebreak import pipeline

        demos = pipeline.STAGES["record-demos"](cfg)
        ctx = Context(cfg)
        jobs = [(ctx.load_demos(demos, n), {}) for n in ctx.personas]
        seen = []
        return ctx.task, jobs, ctx.task.recover_all(jobs, seen.append), seen

    task, jobs, one, seen1 = fits(1)
    task2, _, two, seen2 = fits(2)
    assert task.irl_workers() == 1 and task2.irl_workers() == 2
    assert seen1 == seen2 == list(range(1, len(jobs) + 1))
    for a, b in zip(one, two, strict=True):
        for k in a.arrays:
            np.testing.assert_array_equal(a.arrays[k], b.arrays[k])

    fit = task2.recover

    def failing(demos, setup, stop=None):
        if demos is jobs[1][0]:
            raise ValueError("boom")
        return fit(demos, setup, stop)

    task2.recover = failing
    with pytest.raises(ValueError, match="boom"):
        task2.recover_all(jobs)


def test_a_preconditioned_lbfgs_reaches_the_same_minimum_in_fewer_steps():
    """With the Hessian as preconditioner L-BFGS runs where the curvature is the identity: an
    ill-conditioned quadratic (condition number 1e6) is solved in a few steps instead of
    dozens, to the same point, and the tolerance is still the gradient's in ``theta``."""
    from tiebreak.irl.optim import lbfgs_to_tolerance

    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    A = (Q * np.logspace(-3, 3, 12)) @ Q.T
    b = rng.normal(size=12)

    def f(th):
        return 0.5 * th @ A @ th - b @ th, A @ th - b

    plain, pre = (lbfgs_to_tolerance(f, np.zeros(12), 1000, 1e-6, precondition=P)
                  for P in (None, A))
    want = np.linalg.solve(A, b)  # |theta - want| <= |gradient| / 1e-3
    theta, losses, norms = pre
    assert norms[-1] <= 1e-6 and np.isclose(norms[-1], np.linalg.norm(f(theta)[1]))
    np.testing.assert_allclose(theta, want, rtol=0, atol=1e-3)
    assert len(losses) <= 5 < len(plain[1]) // 4  # plain: dozens of steps (and short of it)
    singular = np.zeros((12, 12))  # no Cholesky factor: plain L-BFGS
    np.testing.assert_array_equal(lbfgs_to_tolerance(f, np.zeros(12), 1000, 1e-6,
                                                     precondition=singular)[0], plain[0])


def test_the_criterion_walk_gives_the_unpreconditioned_fit():
    """The penalty path's preconditioned fits land where a plain fit to the tolerance at the
    chosen penalty lands."""
    m = tiny_mdp(4, S=8, A=3, H=9, F=5)
    demos = Persona("x", 3.0, ()).demonstrate(m, m.rewards, 40, seed=2)
    res = boltzmann_irl_mdp(m, demos, 1.0, selection="ic", tol=1e-7)
    direct = boltzmann_irl_mdp(m, demos, 1.0, l2=res.l2, l2_grid=[res.l2], tol=1e-7)
    np.testing.assert_allclose(res.theta, direct.theta, atol=1e-4)


def test_the_refit_at_the_chosen_penalty_wins_only_clearly_and_converged():
    """The plain refit replaces the walk's fit only with a clearly lower penalised loss (not
    by the noise between two converged fits of one basin) and never at the cost of
    convergence."""
    from tiebreak.irl.boltzmann import _better

    th = np.zeros(2)
    walk = (th, [90.0, 84.25], [1.0, 5e-5])
    assert _better((th, [84.15], [2e-5]), walk, 1e-4)  # another basin, converged
    assert not _better((th, [84.25 - 1e-8], [2e-5]), walk, 1e-4)  # the same basin
    assert not _better((th, [84.0], [3e-3]), walk, 1e-4)  # lower but unconverged
    assert _better((th, [84.0], [3e-3]), (th, [84.25], [5e-3]), 1e-4)  # neither converged
