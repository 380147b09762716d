"""Sweeps on a cluster: the ready Slurm launcher config composes, and a sweep through
submitit (its local executor here) writes the verdict of every cell and the within-vs-percentile
plot."""

import csv

import pytest

from tests.conftest import run_cli


def test_slurm_launcher_takes_partition_time_and_cpus(tmp_path):
    out = run_cli("run", "--cfg", "hydra", "hydra/launcher=slurm", "hydra.launcher.partition=cpu",
                  "hydra.launcher.timeout_min=30", "hydra.launcher.cpus_per_task=4",
                  cwd=tmp_path, check=True).stdout
    assert "SlurmLauncher" in out
    for line in ("partition: cpu", "timeout_min: 30", "cpus_per_task: 4"):
        assert line in out


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
def test_submitit_sweep_writes_a_summary_and_a_percentile_plot(tmp_path):
    run_cli("run", "-m", "hydra/launcher=submitit_local", "demos.seed=0,1",
            "risk.percentile=5,10", "scale=smoke", "plots=false", cwd=tmp_path, check=True)
    (folder,) = (tmp_path / "outputs" / "sweeps").iterdir()
    with open(folder / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 4  # 4 jobs x 4 personas
    assert {float(r["percentile"]) for r in rows} == {5.0, 10.0}
    assert {r["persona"] for r in rows} == {"goal_only", "bomb", "detour", "passage"}
    assert all(r["verdict"] in ("acceptable", "partial", "unacceptable", "uncertain")
               for r in rows)
    assert all(r["verdict"] == "unacceptable" for r in rows if r["persona"] == "bomb")
    assert (folder / "summary.md").read_text().count("\n") == 2 + 16
    assert (folder / "within_vs_percentile.png").stat().st_size > 1000
