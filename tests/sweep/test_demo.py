"""``cops-sweep demo`` (``make demo``, the README's main job) end to end, on a cut-down grid.

The demo reads ``./sweeps/ablation_contr.yaml`` before the shipped spec, so the test puts the
shipped spec there with three of its eight cells and a tiny synthetic set: the same command, the
same code path (run, status, table, registration, closing lines), in well under a minute.
Then the closing lines are run as printed. (That a finished sweep run again trains and
registers nothing is ``tests/sweep/test_models.py``'s.)
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

from tests.helpers.specs import SWEEPS


def _demo_folder(root: Path) -> Path:
    spec = yaml.safe_load((SWEEPS / "ablation_contr.yaml").read_text())
    spec["cells"][1]["grid"] = {"loss.contrastive.n": [45]}  # L_base, one n, one psi_max
    spec["cells"][2]["grid"] = {"loss.contrastive.psi_max": [10]}
    spec["profiles"]["synthetic"]["overrides"] = {
        "data.root": "synthetic-small",
        "data.synthesize": {"preset": "ms2", "frames": 20, "size": [32, 64], "seed": 0},
        "trainer.max_epochs": 1,
        "trainer.limit_train_batches": 2,
        "trainer.limit_val_batches": 1,
    }
    (root / "sweeps").mkdir(parents=True)
    (root / "sweeps" / "ablation_contr.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    return root


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    # The user's environment, not one that already switched MLflow's progress bar off.
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"}
    return subprocess.run(
        args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False
    )


def test_the_demo_runs_publishes_registers_and_its_closing_lines_work(tmp_path: Path) -> None:
    root = _demo_folder(tmp_path / "demo")
    cli = [sys.executable, "-c", "from cops.cli import main; main()"]
    first = _run([*cli, "demo"], root)
    assert first.returncode == 0, first.stderr[-3000:]
    out = first.stdout
    assert "ablation_contr@synthetic (sqlite:///cops-runs/optuna.db): 3/3 done" in out
    assert "| L_base " in out and "| L_base + L_contr |" in out  # the table's rows
    assert "models: ablation_contr-synthetic (3 rows, 3 new)" in out
    assert (root / "cops-runs" / "tables" / "ablation_contr@synthetic").is_dir()
    lines = {
        line.split(":", 1)[0]: line.split(":", 1)[1].strip()
        for line in out.splitlines()
        if line.startswith(("watch:", "eval:", "use:"))
    }
    assert lines["watch"].startswith("cops-sweep ui")
    # The printed eval and use lines, run as a user would paste them.
    evaluated = _run([*cli, *lines["eval"].split()[1:]], root)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert "test_night" in evaluated.stdout
    assert "Downloading artifacts" not in evaluated.stderr  # MLflow's bar, off in a pipe
    use = lines["use"].removeprefix('python -c "').removesuffix('"')
    used = _run([sys.executable, "-c", use + "; print(type(model).__name__)"], root)
    assert used.returncode == 0, used.stderr[-3000:]
    assert used.stdout.strip() == "DepthCompleter"  # (image, sparse) -> depth, in metres
