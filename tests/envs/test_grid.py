import numpy as np
import pytest

from tiebreak.envs.grid import GridGameEnv, MapError
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy, state_visitation


def test_model_rows_are_distributions(grid_mdp):
    P = np.asarray(grid_mdp.transitions)
    assert np.allclose(P.sum(-1), 1.0)
    assert (P >= 0).all()
    # terminals move to the zero-reward sink; the sink absorbs
    for s in np.flatnonzero(grid_mdp.terminal):
        assert np.allclose(P[s, :, grid_mdp.sink], 1.0)
    assert grid_mdp.rewards[grid_mdp.sink] == 0.0


def test_sampled_transitions_match_the_model(grid_env, grid_mdp):
    rng = np.random.default_rng(0)
    n = 4000
    for s in rng.choice(np.flatnonzero(~grid_mdp.terminal), size=6, replace=False):
        a = int(rng.integers(4))
        counts = np.zeros(grid_mdp.n_states)
        for i in range(n):
            grid_env.reset(seed=i)
            grid_env.state = int(s)
            s2, r, *_ = grid_env.step(a)
            counts[s2] += 1
            assert r == grid_mdp.rewards[s2]
        p = np.asarray(grid_mdp.transitions)[s, a]
        assert np.abs(counts / n - p).max() < 4 * np.sqrt(0.25 / n)


def test_env_step_api(grid_env):
    s, info = grid_env.reset(seed=3)
    assert info["position"] == (4, 0)
    s, r, term, trunc, info = grid_env.step(0)
    assert set(info["rewards"]) == {"cell", "step"}
    assert np.isclose(sum(info["rewards"].values()), r)
    assert "@" in grid_env.render()
    with pytest.raises(ValueError):
        grid_env.step(7)


def _route_value(mdp, cells, rewards):
    return sum(rewards[c] for c in cells)


def test_layout_properties(grid_mdp):
    """Optimal collects +1 then +20; skipping +1 is shorter; the long route passes the bomb."""
    m = grid_mdp
    lab = m.state_labels
    _, Q = finite_horizon_vi(m, gamma=1.0)
    pi = greedy_policy(Q)
    visits = state_visitation(m, pi)
    assert visits[lab.index("(3,2)")] > 0.8  # collects the +1 ...
    goal = lab.index("(4,4)*")
    assert visits[goal] > 0.85  # ... then the +20 (in the collected layer)
    assert visits[goal] + visits[lab.index("(4,4)")] > 0.99  # and always reaches the goal
    # deterministic route lengths (slip 0): skipping the +1 is 2 steps shorter
    det = GridGameEnv({"slip": 0.0}).tabular_model()
    _, Qd = finite_horizon_vi(det, gamma=1.0)
    pid = greedy_policy(Qd)
    no_bonus = det.with_rewards(np.where(np.char.startswith(np.array(lab), "(3,2)"),
                                         det.rewards.min(), det.rewards))
    _, Qn = finite_horizon_vi(no_bonus, gamma=1.0)
    steps_opt = state_visitation(det, pid).sum() - state_visitation(det, pid)[det.sink]
    pin = greedy_policy(Qn)
    steps_skip = state_visitation(det, pin).sum() - state_visitation(det, pin)[det.sink]
    assert steps_skip == steps_opt - 2
    assert expected_return(det, pid) > expected_return(det, pin)
    # the long route that collects both (avoiding the bottom cell next to the goal) passes
    # next to the bomb
    avoid = det.with_rewards(np.where(np.char.startswith(np.array(lab), "(4,3)"), -10.0,
                                      det.rewards))
    _, Qa = finite_horizon_vi(avoid, gamma=1.0)
    va = state_visitation(det, greedy_policy(Qa))
    bonus = [i for i, x in enumerate(lab) if x.startswith("(3,2)")]
    near_bomb = [i for i, x in enumerate(lab) if x.split("*")[0] in ("(2,2)", "(1,3)", "(2,4)")]
    assert va[bonus].sum() >= 1 and va[near_bomb].sum() >= 2


@pytest.mark.parametrize("config, message", [
    ({"map": ["S . G", ". ."]}, "ragged"),
    ({"map": ["S . X G"]}, "unknown map character"),
    ({"map": [". . G"]}, "no start"),
    ({"map": ["S . ."]}, "no goal"),
    ({"map": ["S W G"]}, "no goal is reachable"),
    ({"slip": 1.5}, "slip"),
])
def test_bad_maps(config, message):
    with pytest.raises(MapError, match=message):
        GridGameEnv(config)


def test_any_size_map():
    env = GridGameEnv({"map": ["S...G", ".W.W.", "....B", "L+..."], "horizon": 20})
    m = env.tabular_model()
    assert m.n_states == (20 - 2) * 2 + 1
    assert np.allclose(np.asarray(m.transitions).sum(-1), 1)


def test_near_features_mark_the_cells_next_to_each_type():
    """``features=near``: one column per map character with open cells next to it, the same
    cells as the persona token ``near:<type>``; ``type+near`` spans the generated personas'
    rules (a reward on a type, or next to one)."""
    from tiebreak.envs.grid import build_layout, build_model

    cfg = {"map": ["S . L", ". W .", ". . G"], "horizon": 8, "features": "type+near",
           "legend": {".": {}, "S": {"start": True}, "G": {"reward": 5.0, "terminal": True},
                      "L": {"reward": -1.0}, "W": {"wall": True}}}
    layout = build_layout(cfg)
    m = build_model(layout, "near")
    phi = m.features.toarray() if hasattr(m.features, "toarray") else m.features
    assert phi.shape[0] == m.n_states and not phi[m.sink].any()
    cols = {tuple(np.flatnonzero(phi[: layout.n_open, j])) for j in range(phi.shape[1])}
    assert tuple(layout.find("near:L")) in cols and tuple(layout.find("near:W")) in cols
    both = build_model(layout, "type+near").features
    assert both.shape[1] == build_model(layout, "type").features.shape[1] + phi.shape[1]
