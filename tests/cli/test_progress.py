"""Progress where stderr is not a terminal: plain lines, at most every PLAIN_EVERY seconds."""

import time

from tiebreak import progress as prog


def test_plain_lines_for_long_work_and_none_for_short(capsys, monkeypatch):
    with prog.stage("irl"), prog.progress("IRL", 3) as advance:
        advance(0)
    assert capsys.readouterr().err == ""  # quick: nothing

    monkeypatch.setattr(prog, "PLAIN_EVERY", 0.05)
    with prog.stage("irl"), prog.progress("IRL", 3) as advance:
        time.sleep(0.12)
        advance(0)
        advance(1)  # (within PLAIN_EVERY of the last line: not printed)
        time.sleep(0.06)
        advance(2)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "tiebreak: irl running"
    assert lines[1].startswith("tiebreak: IRL: 1/3 (") and lines[2].startswith(
        "tiebreak: IRL: 3/3 (")
    assert lines[3].startswith("tiebreak: irl done in ") and len(lines) == 4


def test_a_piped_pipeline_reports_its_stages(tmp_path, capsys, monkeypatch):
    from tiebreak import pipeline
    from tiebreak.api import compose

    monkeypatch.setattr(prog, "PLAIN_EVERY", 0.0)
    pipeline.run(compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false"]))
    err = capsys.readouterr().err
    for stage in ("train", "demos", "irl", "rollout", "evaluate"):
        assert f"tiebreak: {stage} done in " in err


def test_a_failing_stage_prints_no_done_line(capsys, monkeypatch):
    import pytest

    monkeypatch.setattr(prog, "PLAIN_EVERY", 0.0)
    with pytest.raises(RuntimeError), prog.stage("irl"):
        raise RuntimeError("boom")
    assert "done" not in capsys.readouterr().err
