"""``cops-sweep table | plot`` and ``publish_tables`` on a real sweep.

The synthetic ``ablation_contr`` sweep runs for real through the sweep service (Optuna on
SQLite, MLflow on SQLite) with its ``trivial`` objective (no training; deterministic metrics
per cell and seed), then the commands read it back from either store.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from cops.sweep import Sweep, run_worker, trivial_objective
from cops.sweep.publish import publish_tables
from tests.helpers.cli import cli_output
from tests.helpers.specs import SWEEPS
from tests.helpers.tables import check_tabular

SPEC = str(SWEEPS / "ablation_contr.yaml")


@pytest.fixture(scope="module")
def runs_dir(_mlflow_template: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    shutil.copyfile(_mlflow_template, root / "mlflow.db")
    sweep = Sweep.load(SPEC, profile="synthetic", runs_dir=root)
    sweep.enqueue()
    report = run_worker(sweep, objective=trivial_objective)
    assert report.count("COMPLETE") == 8
    return root


def _table(runs_dir: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    code, out, err = cli_output(
        ["table", SPEC, "--profile", "synthetic", "--runs-dir", str(runs_dir), *extra], capsys
    )
    assert code == 0, err
    return out


def test_table_from_mlflow_and_from_optuna_is_the_same(
    runs_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    markdown = _table(runs_dir, capsys)
    assert markdown == _table(runs_dir, capsys, "--source", "optuna")
    lines = markdown.splitlines()
    assert lines[0].startswith("Performance comparisons of the index number n")
    body = [line for line in lines if line.startswith("| ")][1:]
    assert [c.split("|")[1].strip() for c in body] == ["L_base", "L_base + L_contr", *[""] * 6]
    assert [c.split("|")[2].strip() for c in body] == [
        "-",
        "45",
        "60",
        "75",
        "90",
        "60",
        "60",
        "60",
    ]
    assert "—" not in markdown  # every run complete: no dash, no missing-runs footnote
    cells = "\n".join(body)  # a best and a second best per column
    assert cells.count("**") == 4 and len(re.findall(r"\b_[0-9.]+_", cells)) == 2
    for fmt in ("latex", "csv"):
        assert _table(runs_dir, capsys, "-f", fmt) == _table(
            runs_dir, capsys, "-f", fmt, "--source", "optuna"
        )
    check_tabular(_table(runs_dir, capsys, "--format", "latex"))


def test_table_values_are_the_tracked_metrics(runs_dir: Path) -> None:
    sweep = Sweep.load(SPEC, profile="synthetic", runs_dir=runs_dir)
    results = sweep.results()
    from cops.sweep.publish import sweep_table

    table = sweep_table(sweep)
    # The sweep service's own results frame (Optuna) lays out to the very same table.
    from cops.tables import build_table

    theirs = build_table(table.spec, sweep.cells(), results, seeds=sweep.seeds)
    assert theirs.to_markdown() == table.to_markdown()
    for row in table.rows:
        cell = row.cells[""]
        tracked = results.loc[results["cell"] == cell.cell_id, "test/all/rmse"].item()
        assert row.entries[("", "rmse")].mean == pytest.approx(tracked)


def test_csv_out_file_and_compare_paper(
    runs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "t" / "ablation.csv"
    assert _table(runs_dir, capsys, "--format", "csv", "--out", str(out)) == ""
    assert out.read_text().splitlines()[0] == "loss,n,psi_max,rmse_m,mae_m"
    assert len(out.read_text().splitlines()) == 9
    compared = _table(runs_dir, capsys, "--compare-paper")
    assert "[paper 2.504, " in compared and "[paper 2.411, " in compared


def test_plot_writes_and_logs_the_pngs(
    runs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mlflow.tracking import MlflowClient

    code, out, err = cli_output(
        [
            "plot",
            SPEC,
            "--profile",
            "synthetic",
            "--runs-dir",
            str(runs_dir),
            "--out",
            str(tmp_path),
            "--log",
        ],
        capsys,
    )
    assert code == 0, err
    assert out.split() == [str(tmp_path / "rmse_vs_n.png"), str(tmp_path / "rmse_vs_psi_max.png")]
    assert (tmp_path / "rmse_vs_n.png").read_bytes().startswith(b"\x89PNG")
    parent = err.split()[-1]
    client = MlflowClient(tracking_uri=f"sqlite:///{runs_dir / 'mlflow.db'}")
    logged = {Path(a.path).name for a in client.list_artifacts(parent, "tables")}
    assert {"rmse_vs_n.png", "rmse_vs_psi_max.png"} <= logged
    assert client.get_run(parent).data.tags["cops.role"] == "study"


def test_publish_tables_writes_and_logs_everything(runs_dir: Path, tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient

    sweep = Sweep.load(SPEC, profile="synthetic", runs_dir=runs_dir)
    done = publish_tables(sweep, out_dir=tmp_path)
    names = [p.name for p in done.files]
    assert names == [
        "ablation_contr.md",
        "ablation_contr.tex",
        "ablation_contr.csv",
        "rmse_vs_n.png",
        "rmse_vs_psi_max.png",
    ]
    assert (tmp_path / "ablation_contr.md").read_text() == done.table.to_markdown()
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    assert done.parent_run_id is not None
    logged = {Path(a.path).name for a in client.list_artifacts(done.parent_run_id, "tables")}
    assert set(names) <= logged


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--format", "html"], "error: --format: unknown format 'html'; expected one of"),
        (["--source", "redis"], "error: --source: unknown source 'redis'"),
        (["--profile", "nope"], "error: "),
    ],
)
def test_usage_errors_exit_2_with_one_line(
    runs_dir: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    code, out, err = cli_output(["table", SPEC, "--runs-dir", str(runs_dir), *args], capsys)
    assert code == 2 and out == ""
    assert err.startswith(message) and err.count("\n") == 1


def test_missing_stores_and_specs_without_a_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty"
    for source, option in (("mlflow", "tracking-uri"), ("optuna", "storage")):
        code, _, err = cli_output(
            ["table", SPEC, "--runs-dir", str(empty), "--source", source], capsys
        )
        assert code == 2 and err.startswith(f"error: {option}: no ")
        assert "; run the sweep first" in err
    assert not empty.exists()  # reading created nothing
    search = str(SWEEPS / "search_cops.yaml")
    code, _, err = cli_output(["table", search, "--runs-dir", str(empty)], capsys)
    assert code == 2 and "has no table: block" in err, err
