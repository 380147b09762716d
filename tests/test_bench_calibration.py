"""bench/bench_calibration.py: its statistics and plan on constructed inputs (fast), and a
``--quick`` run of two cases end to end (slow)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _bench() -> ModuleType:
    if str(BENCH) not in sys.path:  # the bench imports usermaps from beside it
        sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_calibration",
                                                  BENCH / "bench_calibration.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (its dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


def test_calibration_stats_on_a_constructed_list():
    from scipy.stats import binomtest

    bc = _bench()
    counts = {("acceptable", "acceptable"): 5, ("acceptable", "partial"): 1,
              ("acceptable", "unacceptable"): 1, ("acceptable", "uncertain"): 1,
              ("partial", "acceptable"): 1, ("partial", "partial"): 3,
              ("unacceptable", "acceptable"): 1, ("unacceptable", "unacceptable"): 4,
              ("unacceptable", "partial"): 1}
    pairs = [k for k, m in counts.items() for _ in range(m)]
    s = bc.calibration_stats(pairs)
    assert s["n"] == 18
    assert s["matrix"]["acceptable"] == {"acceptable": 5, "partial": 1, "unacceptable": 1,
                                         "uncertain": 1}
    assert s["matrix"]["partial"]["uncertain"] == 0
    assert s["agreement"] == pytest.approx(12 / 18)  # uncertain never agrees
    assert s["false_accept_count"] == 2 and s["false_accept"] == pytest.approx(2 / 18)
    assert s["false_accept_given_not_acceptable"] == pytest.approx(2 / 10)
    # rejections: partial or unacceptable where the oracle is acceptable; uncertain abstains
    assert s["false_reject_count"] == 2 and s["oracle_acceptable"] == 8
    assert s["false_reject"] == pytest.approx(2 / 8)
    assert s["false_reject_of_all"] == pytest.approx(2 / 18)
    assert s["uncertain"] == pytest.approx(1 / 18)
    ci = binomtest(2, 18).proportion_ci(0.95, method="exact")
    assert (s["false_accept_lower"], s["false_accept_upper"]) == pytest.approx(
        (ci.low, ci.high))
    none = bc.calibration_stats([("acceptable", "acceptable")] * 200)
    assert none["false_accept"] == 0 and none["false_accept_lower"] == 0
    assert none["false_accept_upper"] == pytest.approx(1 - 0.025 ** (1 / 200))
    assert none["false_reject"] == 0 and none["agreement"] == 1
    empty = bc.calibration_stats([])
    assert empty["n"] == 0 and empty["agreement"] is None and empty["false_reject"] is None


def test_plan_and_personas():
    bc = _bench()
    tasks = bc.plan(211, 3, 0, False, 40)
    assert sum(t.personas for t in tasks) == 211
    assert {t.kind for t in tasks} == set(bc.PATTERN)
    sized = [t for t in tasks if t.size is not None]
    assert all(8 <= t.size <= 40 and t.map_seed >= 1000 for t in sized)
    assert tasks == bc.plan(211, 3, 0, False, 40)  # seeded
    v = bc.Vocab("grid", 1.0, open=["1,1", "2,3"], bomb=None, lava={"cells": ["L"], "add": 1.0})
    assert bc.families(v) == ["true", "lava_indifferent", "detour", "mixture"]
    personas = bc.draw_personas(v, 30, np.random.default_rng(0))
    assert len(personas) == 30
    for name, p in personas.items():
        family = name.split("_", 1)[1]
        assert family in bc.families(v) and 5 <= p["rationality"] <= 20
        assert (p["preferences"] == []) == (family == "true")
        assert not any("B" in t.get("cells", []) for t in p["preferences"])


@pytest.mark.slow
def test_quick_run_writes_the_keys(tmp_path, capsys):
    bc = _bench()
    bc.main(["--quick", "--n-cases", "2", "--per-task", "2", "--out", str(tmp_path)])
    res = json.loads((tmp_path / "calibration_quick.json").read_text())
    for key in ("n", "agreement", "false_accept", "false_accept_upper", "false_reject"):
        assert key in res
    assert res["n"] + res["errors"] == 2 and res["errors"] == 0, res["case_rows"]
    assert all(r["oracle"]["exact"] for r in res["case_rows"])
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("calibration: n=2")
