"""The command line: bad specs exit 2 with one line naming the field and create nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.cli import cli_output, files_under
from tests.helpers.specs import SWEEPS, cli_args, tiny_spec, write_spec

BAD = {
    "unknown key": (lambda s: s.update(seeds_=[1]), "seeds_: unknown key"),
    "unknown network": (
        lambda s: s["base"]["overrides"].update({"network.name": "resnet50"}),
        "network.name: unknown network 'resnet50'",
    ),
    "inverted range": (
        lambda s: (
            s.pop("cells"),
            s.update(
                mode="search",
                search={
                    "n_trials": 2,
                    "space": {"optim.lr": {"type": "float", "low": 1.0, "high": 0.1}},
                },
            ),
        ),
        "search.space.optim.lr: inverted range",
    ),
    "empty grid": (
        lambda s: s["cells"][1]["grid"].update({"loss.contrastive.n": []}),
        "cells[1].grid: loss.contrastive.n: empty grid",
    ),
    "duplicate labels": (
        lambda s: s["cells"].append({"label": "L_base", "overrides": {"optim.lr": 0.3}}),
        "cells[2].label: duplicate label 'L_base'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", ["validate", "run", "status", "worker"])
def test_bad_spec_exits_2_names_the_field_and_creates_nothing(
    case: str, command: str, workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mutate, needle = BAD[case]
    spec = tiny_spec()
    mutate(spec)
    path = write_spec(workdir / "bad.yaml", spec)
    before = files_under(workdir)
    args = [command, str(path)]
    if command != "validate":
        args += cli_args(workdir, heartbeat=command != "status")
    if command == "run":
        args += ["--workers", "2", "--objective", "trivial"]
    code, _, err = cli_output(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0]
    assert str(path) in lines[0]
    assert files_under(workdir) == before  # no database, no runs folder, no log
    assert not (workdir / "cops-runs").exists() and not (workdir / "mlruns").exists()


def test_unknown_profile_exits_2_and_creates_nothing(
    workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_spec(workdir / "ok.yaml", tiny_spec())
    for command in ("validate", "run"):
        code, _, err = cli_output([command, str(path), "--profile", "nightly"], capsys)
        assert code == 2
        assert "profile: unknown profile 'nightly'" in err
    assert files_under(workdir) == {Path("ok.yaml")}


def test_bad_storage_url_exits_2(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_spec(workdir / "ok.yaml", tiny_spec())
    code, _, err = cli_output(
        ["run", str(path), "--storage", "redis://u:secret@host/0", "--objective", "trivial"], capsys
    )
    assert code == 2
    assert err.startswith("error: storage:") and "secret" not in err
    code, _, err = cli_output(["run", str(path), "--objective", "nope"], capsys)
    assert code == 2 and "--objective: unknown objective 'nope'" in err
    assert files_under(workdir) == {Path("ok.yaml")}


def test_validate_prints_every_profile(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = cli_output(["validate", str(SWEEPS / "ablation_contr.yaml")], capsys)
    assert code == 0, err
    assert "ablation_contr (grid)" in out
    assert "paper (8 trials: 8 cells x 1 seed)" in out and "synthetic (8 trials" in out
    assert files_under(workdir) == set()


def test_status_and_studies_on_an_empty_store_create_nothing(
    workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_spec(workdir / "ok.yaml", tiny_spec())
    code, out, _ = cli_output(["status", str(path), *cli_args(workdir, heartbeat=False)], capsys)
    assert code == 0 and "tiny@paper" in out and "0/3 done" in out
    code, out, _ = cli_output(
        ["studies", "--storage", f"sqlite:///{workdir / 'optuna.db'}"], capsys
    )
    assert code == 0 and "no studies" in out
    assert files_under(workdir) == {Path("ok.yaml")}


def test_help_reads_as_paragraphs_and_keeps_its_placeholders(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A docstring's line breaks are not the terminal's: a wide terminal shows a command's
    summary on one line, and ``<runs dir>`` is not taken for markup and dropped."""
    monkeypatch.setenv("COLUMNS", "200")
    code, out, _ = cli_output(["--help"], capsys)
    assert code == 0
    assert "or a SLURM job array. Exits 1 when a trial of this run failed" in out
    code, out, _ = cli_output(["run", "--help"], capsys)
    assert code == 0 and "(default: sqlite:///<runs dir>/optuna.db)" in out, out
    code, out, _ = cli_output(["data", "--help"], capsys)
    assert code == 0 and "write the synthetic all-day set" in out


def test_validate_prints_every_error_one_per_line(
    workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tiny_spec("bad", seeds=(0, 0))
    spec["objective"]["direction"] = "sideways"
    spec["bogus"] = 1
    path = write_spec(workdir / "bad.yaml", spec)
    code, _, err = cli_output(["validate", str(path)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 3, err
    assert lines[0] == "error: " + str(path) + ": seeds: seeds must be distinct (and 2 more)"
    assert lines[1].endswith("objective.direction: Input should be 'minimize' or 'maximize'")
    assert lines[2] == f"error: {path}: bogus: unknown key"
    assert files_under(workdir) == {Path("bad.yaml")}
