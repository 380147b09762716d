"""Thin typer CLI: parses flags, composes the Hydra config, runs a stage, reports.

Every command takes Hydra overrides as trailing arguments (``tiebreak irl irl.lr=0.05``),
``--cfg`` prints the composed config, ``-m/--multirun`` sweeps with Hydra's own sweeper and
launchers (``hydra/launcher=joblib``, ``hydra/launcher=submitit_local``), and ``--json`` prints
the stage's result as JSON and nothing else on stdout.

One idea a module: ``commands`` (the typer app and ``main``), ``execute`` (running a stage, here
or as multirun jobs), ``hydra_glue`` (composition, ``--cfg``, a sweep's jobs and folders),
``render`` (a stage's result on the terminal), ``records`` (``runs``, ``compare``, ``show``) and
``text`` (output hygiene).
"""

from tiebreak.cli.commands import app, main
from tiebreak.cli.records import COLLAPSE_FROM, _collapsed, _verdict_cell
from tiebreak.cli.render import _report

__all__ = ["COLLAPSE_FROM", "_collapsed", "_report", "_verdict_cell", "app", "main"]
