"""Property-based tests over random valid grid maps and personas (hypothesis)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tiebreak.demos.personas import Persona
from tiebreak.envs.grid import GridGameEnv, MapError
from tiebreak.irl.maxent import maxent_irl_mdp
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy


@st.composite
def grid_maps(draw):
    h, w = draw(st.integers(2, 4)), draw(st.integers(3, 5))
    cells = draw(st.lists(st.sampled_from(". . . . W L B +".split()), min_size=h * w,
                          max_size=h * w))
    start, goal = draw(st.lists(st.integers(0, h * w - 1), min_size=2, max_size=2,
                                unique=True))
    cells[start], cells[goal] = "S", "G"
    rows = [" ".join(cells[r * w:(r + 1) * w]) for r in range(h)]
    slip = draw(st.sampled_from([0.0, 0.1, 0.2, 0.4]))
    return {"map": rows, "slip": slip, "horizon": draw(st.integers(5, 15))}


def _env(cfg):
    try:
        return GridGameEnv(cfg)
    except MapError:
        assume(False)


personas = st.builds(lambda c, add, beta: Persona("p", beta, ({"cells": [c], "add": add,
                                                               "value": None},)),
                     st.sampled_from(["S", "G", "."]), st.floats(-5, 5), st.floats(0.5, 20))

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.filter_too_much])


@SETTINGS
@given(grid_maps())
def test_model_rows_are_distributions(cfg):
    m = _env(cfg).tabular_model()
    assert np.allclose(np.asarray(m.transitions).sum(-1), 1.0) and (np.asarray(m.transitions) >= 0).all()
    assert m.rewards[m.sink] == 0.0 and m.terminal[m.sink]


@SETTINGS
@given(grid_maps(), personas, st.integers(0, 100))
def test_value_iteration_beats_every_persona(cfg, persona, seed):
    env = _env(cfg)
    m = env.tabular_model()
    try:
        reward = persona.reward(m, env.states_matching)
    except MapError:
        assume(False)
    _, Q = finite_horizon_vi(m)
    best = expected_return(m, greedy_policy(Q))
    assert best >= expected_return(m, persona.policy(m, reward)) - 1e-9
    demos = persona.demonstrate(m, reward, 5, seed)
    res = maxent_irl_mdp(m, demos, 1.0, iterations=20, lr=0.1)
    assert np.isfinite(res.rewards).all() and np.isfinite(res.loss).all()


@pytest.fixture(scope="module")
def store_root(tmp_path_factory):
    return tmp_path_factory.mktemp("props")


@settings(max_examples=8, deadline=None, suppress_health_check=[
    HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture])
@given(grid_maps(), st.floats(0.5, 50), st.floats(-5, 5))
def test_evaluate_never_crashes_on_valid_input(store_root, cfg, percentile, add):
    from tiebreak import pipeline as stages
    from tiebreak.api import compose

    _env(cfg)
    rows = "[" + ",".join(f"'{r}'" for r in cfg["map"]) + "]"
    overrides = ["scale=smoke", f"artifacts.root={store_root}", "plots=false",
                 f"env.map={rows}", f"env.slip={cfg['slip']}", f"env.horizon={cfg['horizon']}",
                 "rollout.n=300", "demos.n=4", "irl.iterations=20", "learner=value_iteration",
                 f"risk.percentile={percentile}", "personas.goal_only.preferences.0.cells=[S]",
                 "personas.bomb.preferences.0.cells=[G]",
                 "personas.detour.preferences.0.cells=[G]",
                 "personas.passage.preferences.0.cells=[S]",
                 f"personas.detour.preferences.0.add={add}"]
    res = stages.run(compose(overrides)).summary
    assert res["bounds"]["lower"] <= res["bounds"]["upper"]
    for p in res["personas"].values():
        assert p["verdict"] in {"acceptable", "partial", "unacceptable", "uncertain"}
        assert 0.0 <= p["within_fraction"] <= 1.0
