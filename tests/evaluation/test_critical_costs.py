import numpy as np

from tiebreak.api import compose
from tiebreak.evaluation.critical_costs import crossing
from tiebreak.evaluation.exact import return_distribution
from tiebreak.pipeline import Context
from tiebreak.pipeline.stages import cost_sweep


def test_crossing_interpolates():
    c = np.array([0.0, 1.0, 2.0])
    assert np.isclose(crossing(c, np.array([1.0, 0.6, 0.0]), 0.8), 0.5)
    assert crossing(c, np.array([1.0, 0.9, 0.85]), 0.8) is None
    assert crossing(c, np.array([0.1, 0.0, 0.0]), 0.8) == 0.0


def test_sweep_finds_the_planted_critical_cost(tmp_path):
    """Routes A and B mirror each other, so the user's return is the optimal one minus δ: the
    within fraction at δ is P(R_opt >= lower + δ), computed exactly from the optimal policy."""
    costs = [0.0, 0.2, 0.5, 0.8, 1.1]
    cfg = compose(["env=two_routes", f"artifacts.root={tmp_path}", "rollout.n=4000",
                   f"sweep.costs=[{','.join(map(str, costs))}]", "plots=false"])
    res = cost_sweep(cfg).summary
    ctx = Context(cfg)
    pi = ctx.store.find("train", ctx.key("train")).arrays("policy")["policy"]
    d = return_distribution(ctx.task.mdp, pi)
    lower = res["rows"][0]["lower"]
    planted = [float(d.probs[d.values >= lower + c - 1e-9].sum()) for c in costs]
    got = [r["within_fraction"] for r in res["rows"]]
    assert np.allclose(got, planted, atol=0.03), (got, planted)
    expect = crossing(np.array(costs), np.array(planted), 0.8)
    assert abs(res["critical_cost_acceptable"] - expect) < 0.1
    assert res["rows"][0]["verdict"] == "acceptable"
    assert res["rows"][-1]["verdict"] == "unacceptable"


def test_the_sweep_key_holds_the_remedy(tmp_path):
    from tiebreak.pipeline import Context
    from tiebreak.pipeline.stages import sweep_config

    keys = [sweep_config(Context(compose(["env=two_routes", f"relearn={r}",
                                          f"artifacts.root={tmp_path}"])))
            for r in ("ties", "filter")]
    assert keys[0]["relearn"] != keys[1]["relearn"]
