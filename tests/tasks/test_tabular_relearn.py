"""Re-learning methods judged by the same evaluate loop; preference_kept; the tie-break bound."""

import pytest

from tiebreak import pipeline
from tiebreak.api import compose
from tiebreak.mdp import expected_return


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("relearn")
    base = ["scale=smoke", f"artifacts.root={root}", "plots=false"]
    return {m: (compose([*base, f"relearn={m}"]),
                pipeline.run(compose([*base, f"relearn={m}"])).summary)
            for m in ("filter", "ties", "bounded", "segments")}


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
    bad = run_cli("run", "env=highway", "relearn=bounded", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn=bounded does not apply to env=highway" in bad.stderr
    bad = run_cli("run", "relearn=segments", "relearn.samples=8", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn.samples applies to env=highway only" in bad.stderr
    bad = run_cli("run", "relearn=segments", "relearn.min_in_bounds=0", cwd=tmp_path)
    assert bad.returncode == 2 and "relearn.min_in_bounds=0.0 is out of range" in bad.stderr
    bad = run_cli("run", "relearn=bounded", "irl=maxent", "irl.absorbing=learned",
                  cwd=tmp_path)
    assert bad.returncode == 2 and "use irl.absorbing=zero" in bad.stderr
    for method in ("bounded", "segments"):  # refused before any stage writes
        bad = run_cli("run", f"relearn={method}", "risk.gamma=0.9",
                      f"artifacts.root={tmp_path / method}", cwd=tmp_path)
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
        assert f"relearn={method} plans on the undiscounted return" in bad.stderr
        assert not (tmp_path / method).exists() or not any((tmp_path / method).rglob("*.npz"))


def test_segments_cut_each_demonstration_at_its_first_risky_state(results):
    """Segment filtering keeps, of every demonstration, the steps before its first arrival in
    a state from which even the best continuation, given the return so far, ends inside the
    bounds with probability below ``risk.acceptable``: a prefix; the bomb-lover's step onto
    the bomb (outside the bounds for certain) is never evidence; Boltzmann-rational IRL reads
    only the kept steps."""
    from types import SimpleNamespace

    import numpy as np

    from tiebreak.irl.boltzmann import _steps
    from tiebreak.tasks.tabular_relearn import risky_prefix
    from tiebreak.trajectories import STEP_KEEP, Episodes

    cfg, res = results["segments"]
    ctx = pipeline.Context(cfg)
    task = ctx.task
    b = res["bounds"]
    bounds = SimpleNamespace(lower=b["lower"],
                             upper=b["upper"] if b["upper"] is not None else np.inf)
    demos = ctx.load_demos(ctx.require("demos"), "bomb")
    keep, best = risky_prefix(task, demos, bounds, float(cfg.risk.acceptable))
    assert not (np.diff(keep.astype(int), axis=1) > 0).any()  # a prefix
    step = demos.step_mask()
    first_bad = np.where(step & (best < cfg.risk.acceptable), np.arange(step.shape[1]), 99).min(1)
    assert (keep.sum(1) == np.minimum(first_bad, demos.lengths)).all()
    ends_outside = ~((demos.returns() >= b["lower"] - 1e-9) & (demos.returns() <= b["upper"] + 1e-9))
    last = keep[np.arange(len(demos)), demos.lengths - 1]
    assert ends_outside.any() and not last[ends_outside].any()
    assert np.allclose(best[np.arange(len(demos)), demos.lengths - 1][ends_outside], 0.0)
    marked = Episodes(demos.actions, demos.rewards, demos.lengths, demos.terminated,
                      demos.states, extras={STEP_KEEP: keep})
    assert len(_steps(marked, task.mdp.horizon).s) == keep.sum()
    after = res["personas"]["bomb"]["relearned"]
    rec = after["recovered"]
    assert after["method"] == "segments" and rec["min_in_bounds"] == cfg.risk.acceptable
    assert 0 < rec["steps_share"] < 1 and rec["cut_demos"] >= 1
    for name in ("goal_only", "detour"):  # judged like every remedy
        assert res["personas"][name]["relearned"]["method"] == "segments"


@pytest.mark.parametrize("method", ["bounded", "segments"])
def test_bounded_planning_risks_no_more_than_the_optimum(results, method):
    """Both plan against the bounds: the re-learned policy's exact in-bounds probability is
    at least, and its expected shortfall at most, the reference's: the exact optimum's
    (recomputed here), or an acceptable user policy's own where that is laxer."""
    import numpy as np

    cfg, res = results[method]
    task = pipeline.Context(cfg).task
    b = res["bounds"]
    d = task.return_distribution(task.optimum[0], 1.0)
    inside = (d.values >= b["lower"] - 1e-9) & (d.values <= b["upper"] + 1e-9)
    ref_in = float(d.probs[inside].sum())
    ref_short = float((d.probs * np.maximum(b["lower"] - d.values, 0)).sum())
    for name, entry in res["personas"].items():
        rec = entry["relearned"]["recovered"]
        assert rec["method"] == method
        if rec["reference"] == "optimal":
            assert rec["within_reference"] == pytest.approx(ref_in)
            assert rec["shortfall_reference"] == pytest.approx(ref_short)
        else:  # an acceptable user policy: its own risk, where laxer
            assert entry["within_fraction"] >= cfg.risk.acceptable - 0.1
            assert rec["within_reference"] <= ref_in + 1e-12
            assert rec["within_reference"] >= cfg.risk.acceptable
        assert rec["within_planned"] >= rec["within_reference"] - 1e-9, name
        assert rec["shortfall_planned"] <= rec["shortfall_reference"] + 1e-9, name
    assert res["personas"]["bomb"]["relearned"]["recovered"]["reference"] == "optimal"


def test_segments_on_the_thesis_grid(tmp_path):
    """The default run (20 demonstrations), ``relearn=segments``: the detour keeps part of its
    preference where ``filter`` keeps none, and the passage, which the tie-break slack let
    wander, is acceptable; neither ends outside the bounds more often than the optimum."""
    res = pipeline.run(compose([f"artifacts.root={tmp_path}", "plots=false",
                                "relearn=segments"])).summary
    p = res["personas"]
    assert p["detour"]["relearned"]["verdict"] == "acceptable"
    assert p["detour"]["relearned"]["preference_kept"] > 0.02
    assert p["passage"]["relearned"]["verdict"] == "acceptable"
    for name in ("detour", "passage"):
        rec = p[name]["relearned"]["recovered"]
        assert rec["within_planned"] >= rec["within_reference"] - 1e-9
    # preference_kept_own: the same ratio under the persona's own reward (recomputed here)
    from tiebreak.config import plain
    from tiebreak.demos.personas import Persona

    cfg = compose([f"artifacts.root={tmp_path}", "plots=false", "relearn=segments"])
    ctx = pipeline.Context(cfg)
    task, name = ctx.task, "detour"
    own = Persona.from_config(name, plain(cfg.personas[name])).reward(task.mdp,
                                                                      task.states_matching)
    relearned = ctx.require("evaluate").arrays(f"relearned_{name}")["policy"]
    user = ctx.require("irl").arrays(f"user_{name}")["policy"]
    u_opt, u_user = (expected_return(task.mdp, x, rewards=own) for x in (task.optimum[0], user))
    want = (expected_return(task.mdp, relearned, rewards=own) - u_opt) / (u_user - u_opt)
    assert p[name]["relearned"]["preference_kept_own"] == pytest.approx(want)


def test_bounded_plans_share_threads_only_while_each_fits_the_threaded_budget():
    """Personas planned against the bounds on threads each hold a plan (the augmented policy
    table and a backward step's arrays): above the threaded budget they are judged one at a
    time, as large re-learning tables are."""
    from tiebreak.api import compose
    from tiebreak.tasks import task_class
    from tiebreak.tasks.tabular_budget import THREADED_TABLES, evaluate_threads

    cfg = compose(["relearn=bounded", "runner.workers=2"])
    assert evaluate_threads(cfg, 1e3) == 2
    assert evaluate_threads(cfg, 1e3, plan_bytes=THREADED_TABLES + 1) == 1
    task = task_class(str(cfg.env.kind))(cfg)
    assert task.evaluate_workers() == 2  # the grid's plan is small
    assert 0 < task.augmented.bytes() < THREADED_TABLES


def test_a_plan_larger_than_the_memory_limit_is_refused_before_anything_is_written(tmp_path):
    from tests.conftest import run_cli

    # Taxi's plan on the whole lattice is about 0.7 GiB, its other arrays about 0.2
    bad = run_cli("run", "env=taxi", "relearn=bounded", "limits.memory_gb=0.5",
                  f"artifacts.root={tmp_path / 'store'}", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "relearn=bounded on env=taxi plans with about 0.7 GiB" in bad.stderr
    assert "limits.memory_gb" in bad.stderr and not (tmp_path / "store").exists()
