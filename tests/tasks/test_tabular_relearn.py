"""Re-learning methods judged by the same evaluate loop; preference_kept; the tie-break bound."""

import pytest

from tiebreak import pipeline
from tiebreak.api import compose
from tiebreak.mdp import expected_return, finite_horizon_vi


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("relearn")
    base = ["scale=smoke", f"artifacts.root={root}", "plots=false"]
    return {m: (compose([*base, f"relearn={m}"]),
                pipeline.run(compose([*base, f"relearn={m}"])).summary)
            for m in ("filter", "ties", "segments")}


def test_tiebreak_keeps_the_preference_and_drops_the_risk(results):
    cfg, res = results["ties"]
    _, filt = results["filter"]
    p = res["personas"]
    for name in ("goal_only", "bomb", "detour"):
        assert p[name]["relearned"]["method"] == "ties"
        assert p[name]["relearned"]["verdict"] == "acceptable"
    assert p["goal_only"]["relearned"]["preference_kept"] > 0.95
    # its preference is the risk; at this scale (5 demonstrations) the recovered reward also
    # favours a few cells the tie-break can keep (0.18); the full-scale check is below
    assert abs(p["bomb"]["relearned"]["preference_kept"]) < 0.25
    assert filt["personas"]["bomb"]["relearned"]["preference_kept"] is None  # none kept
    assert filt["personas"]["detour"]["relearned"]["method"] == "filter"


def test_bomb_keeps_nothing_of_its_preference_at_full_scale(tmp_path):
    """The default run (20 demonstrations): the bomb-lover's whole preference is the risk."""
    res = pipeline.run(compose([f"artifacts.root={tmp_path}", "plots=false",
                                "relearn=ties", "rollout.n=2000"])).summary
    after = res["personas"]["bomb"]["relearned"]
    assert after["verdict"] == "acceptable" and abs(after["preference_kept"]) < 0.05


def test_the_true_return_loss_is_at_most_horizon_times_epsilon(results):
    cfg, _ = results["ties"]
    ctx = pipeline.Context(cfg)
    task = ctx.task
    irl = ctx.require("irl")
    for eps in (0.0, 0.3, 1.0, 5.0):
        method = compose(["scale=smoke", "relearn=ties", f"relearn.epsilon={eps}"]).relearn
        for name in ("goal_only", "bomb", "detour"):
            policy, rec = task.relearn(method, irl.arrays(f"user_{name}"), None, {})
            loss = task.optimum[1] - expected_return(task.mdp, policy)
            assert -1e-9 <= loss <= task.mdp.horizon * eps + 1e-9, (name, eps, loss)
            if eps == 0.0:
                assert loss < 1e-9  # only optimal actions: the optimal value
            assert rec.summary["loss_bound"] == pytest.approx(task.mdp.horizon * eps)


def test_epsilon_counts_the_maps_step_cost(tmp_path):
    """On grid tasks ``relearn.epsilon`` is in units of the thesis grid's step cost (0.3): a
    generated map scales its step penalty to its size, and epsilon with it; the loss bound
    still holds in the map's own reward units."""
    import numpy as np

    from tiebreak.pipeline.context import Context

    grid = Context(compose([f"artifacts.root={tmp_path}"])).task
    assert grid.epsilon_unit == 1.0
    cfg = compose(["env=generated", "env.generate.rows=12", f"artifacts.root={tmp_path}"])
    task = Context(cfg).task
    assert task.epsilon_unit == pytest.approx((3.0 / 24) / 0.3)
    rewards = np.random.default_rng(0).normal(size=task.mdp.n_states)  # any user reward
    policy, rec = task.relearn(cfg.relearn, {"rewards": rewards}, None, {})
    assert cfg.relearn.epsilon is None  # the task kind's default slack
    eps = task.relearn_epsilon * task.epsilon_unit
    assert rec.summary["epsilon"] == pytest.approx(eps)
    loss = task.optimum[1] - expected_return(task.mdp, policy)
    assert -1e-9 <= loss <= task.mdp.horizon * eps + 1e-9


def test_relearn_methods_are_validated(tmp_path):
    from tests.conftest import run_cli

    bad = run_cli("run", "env=highway", "relearn=prior", cwd=tmp_path)  # tabular only
    assert bad.returncode == 2 and "relearn=prior does not apply to env=highway" in bad.stderr
    bad = run_cli("run", "relearn=ties", "relearn.epsilon=-1", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn.epsilon=-1.0 is out of range" in bad.stderr
    bad = run_cli("run", "relearn=segments", "irl=maxent", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn=segments needs irl=boltzmann" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    bad = run_cli("run", "env=highway", "relearn=segments", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn=segments does not apply to env=highway" in bad.stderr


def test_segments_drop_the_decisions_beyond_the_slack(results):
    """Segment filtering keeps, of every demonstration, the decisions whose true-reward value
    is within the slack of the best: an optimal episode keeps all of them, a costlier first
    action is dropped; the bomb-lover's risky choices are dropped and what is left of its
    demonstrations is the evidence; Boltzmann-rational IRL reads only the kept steps."""
    import numpy as np

    from tiebreak.irl.boltzmann import _steps
    from tiebreak.trajectories import STEP_KEEP, Episodes

    cfg, res = results["segments"]
    ctx = pipeline.Context(cfg)
    task = ctx.task
    eps = task.relearn_slack(cfg.relearn)
    assert eps == pytest.approx(task.relearn_epsilon * task.epsilon_unit)
    opt = task.rollout(task.optimum[0], 100, np.random.SeedSequence(3), "optimal")
    assert (task.allowed_steps(opt, eps) == opt.step_mask()).all()
    V, Q = finite_horizon_vi(task.mdp)
    s0 = int(np.argmax(task.mdp.start))
    worst = int(np.argmin(Q[0, s0]))
    assert Q[0, s0, worst] < V[0, s0] - eps  # (a costly first action exists here)
    bad = Episodes(np.where(np.arange(opt.horizon) == 0, worst, opt.actions), opt.rewards,
                   opt.lengths, opt.terminated, opt.states)
    assert not task.allowed_steps(bad, eps)[:, 0].any()
    demos = ctx.load_demos(ctx.require("demos"), "bomb")
    keep = task.allowed_steps(demos, eps)
    assert (keep.sum(1) < demos.lengths).any()  # risky choices found and dropped
    marked = Episodes(demos.actions, demos.rewards, demos.lengths, demos.terminated,
                      demos.states, extras={STEP_KEEP: keep})
    assert len(_steps(marked, task.mdp.horizon).s) == keep.sum()
    after = res["personas"]["bomb"]["relearned"]
    rec = after["recovered"]
    assert after["method"] == "segments" and rec["epsilon"] == pytest.approx(eps)
    assert 0 < rec["steps_share"] < 1 and rec["cut_demos"] >= 1
    for name in ("goal_only", "detour"):  # judged like every remedy
        assert res["personas"][name]["relearned"]["method"] == "segments"
