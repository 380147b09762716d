"""Highway's segment filtering (tiebreak.tasks.highway_relearn.relearn_segments): the cut at
the first risky state, the choice model fitted on the kept prefixes only, the re-learned planner."""

from __future__ import annotations

import numpy as np
import pytest

from tiebreak.api import compose
from tiebreak.tasks.highway import HighwayTask
from tiebreak.tasks.highway_episodes import run_episodes
from tiebreak.tasks.highway_relearn import no_crash_share, relearn_segments, risky_prefix
from tiebreak.trajectories import STEP_KEEP, Episodes

SMOKE = ["env=highway", "scale=smoke", "env.highway.duration=8", "irl=choice",
         "relearn=segments"]


@pytest.fixture(scope="module")
def crasher():
    task = HighwayTask(compose(SMOKE))
    params = dict(task.cfg.personas.crasher.driver)
    eps = run_episodes(task.env_config, {"kind": "scripted", "params": params}, range(8))
    assert eps.terminated.sum() >= 3  # the crasher's episodes crash
    return task, eps


def test_a_crash_cuts_the_demonstration_before_the_state_it_could_not_leave(crasher):
    task, eps = crasher
    share = no_crash_share(task, eps, 4)
    step = eps.step_mask()
    assert np.isfinite(share[step]).all() and np.isnan(share[~step]).all()
    assert ((share[step] >= 0) & (share[step] <= 1)).all()
    keep, after = risky_prefix(task, eps, 0.9, 4)
    assert not (keep & ~step).any()
    for i in range(len(eps)):
        k = int(keep[i].sum())
        assert keep[i, :k].all() and not keep[i, k:].any()  # a prefix
        assert (after[i, :k] >= 0.9).all()  # every kept step leads into a safe state
        if k < eps.lengths[i]:
            assert after[i, k] < 0.9  # the first dropped step leads into a risky one
        if eps.terminated[i]:  # the crash itself is never evidence
            assert k < eps.lengths[i] and after[i, eps.lengths[i] - 1] == 0.0
    # a stricter rule keeps no more, a laxer one no less
    strict, _ = risky_prefix(task, eps, 1.0, 4)
    assert (strict <= keep).all()


def test_the_choice_model_reads_only_the_kept_decisions(crasher):
    task, eps = crasher
    keep, _ = risky_prefix(task, eps, 0.9, 4)
    has = keep.any(1)
    cut = Episodes(eps.actions, eps.rewards, eps.lengths, eps.terminated, eps.states,
                   eps.features, {**eps.extras, STEP_KEEP: keep}).subset(has)
    rec = task.recover(cut, {})
    assert rec.summary["decisions"] == int(keep.sum()) < int(eps.lengths.sum())


def test_segments_relearns_the_planner_of_the_kept_prefixes(crasher):
    task, eps = crasher
    user = task.recover(eps, {}).arrays
    spec, rec = relearn_segments(task, task.cfg.relearn, user, None, {}, eps)
    keep, _ = risky_prefix(task, eps, float(task.cfg.risk.acceptable), 8)
    s = rec.summary
    assert s["method"] == "segments" and s["samples"] == 8
    assert s["kept_steps"] == int(keep.sum()) and s["demos_used"] == int(keep.any(1).sum())
    assert s["cut_demos"] >= int(eps.terminated.sum())
    assert spec["kind"] == "planner" and spec["reward"]["kind"] == "linear"
    assert relearn_segments(task, task.cfg.relearn, user, None, {}, None) is None


@pytest.mark.slow  # a highway run end to end in a subprocess
def test_highway_run_with_segments(tmp_path):
    import json

    from tests.conftest import run_cli

    out = json.loads(run_cli("run", "env=highway", "scale=smoke", "env.highway.duration=5",
                             "relearn=segments", "plots=false", "--json", cwd=tmp_path,
                             check=True).stdout)
    for p in out["personas"].values():
        after = p["relearned"]
        assert after["method"] == "segments" and after["verdict"] is not None
        rec = after["recovered"]
        assert rec["kept_steps"] == rec["decisions"] > 0 and rec["samples"] == 8
        assert 0.0 <= after["collision_rate"] <= 1.0
    assert out["personas"]["crasher"]["relearned"]["recovered"]["cut_demos"] >= 1


def test_recorded_demonstrations_shorter_than_the_env_horizon_are_cut_too(crasher):
    """A keyboard recording is padded to its longest episode, not to the env's horizon."""
    task, eps = crasher
    T = int(eps.lengths.max())
    short = Episodes(eps.actions[:, :T], eps.rewards[:, :T], eps.lengths, eps.terminated,
                     None, eps.features[:, :T + 1], eps.extras)
    keep, after = risky_prefix(task, short, 0.9, 4)
    full, _ = risky_prefix(task, eps, 0.9, 4)
    assert keep.shape == (len(eps), T)
    np.testing.assert_array_equal(keep, full[:, :T])
