"""A new user's path, each break that it used to hit held by a test.

1. The lock installs from plain PyPI (``tests/test_install.py``).
2. ``cops-sweep run ablation_contr.yaml`` (no ``sweeps/``) resolves the spec by name.
3. ``--data-root`` and ``--set`` point a sweep at real data, and are its study's identity.
4. A sweep that cannot succeed is refused before anything is created, and a failed cell makes
   ``run`` exit non-zero with its reason.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import optuna
import pytest

from cops import schema
from cops.data.synth import write_synthetic
from cops.sweep import Sweep
from cops.sweep.cells import UserOverrides
from tests.helpers.cli import cli_output, files_under
from tests.helpers.specs import SWEEPS, cli_args, fit_spec, tiny_spec, write_spec


@pytest.fixture
def empty_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working directory outside the repository (no ``sweeps/`` folder)."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    return cwd


# -- 2. specs by name ------------------------------------------------------------------------


def test_a_spec_resolves_by_name_from_any_directory(
    empty_cwd: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ("ablation_contr", "ablation_contr.yaml"):
        code, out, err = cli_output(["validate", name], capsys)
        assert code == 0, err
        assert out.startswith("ok  ") and "cops/specs/ablation_contr.yaml" in out
    code, out, _ = cli_output(["specs"], capsys)
    line = next(x for x in out.splitlines() if x.startswith("ablation_contr "))
    assert line.split()[:4] == ["ablation_contr", "shipped", "grid", "8"]
    assert files_under(empty_cwd) == set()  # looking a spec up writes nothing


def test_the_working_directory_sweeps_folder_comes_before_the_shipped_specs(
    empty_cwd: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (empty_cwd / "sweeps").mkdir()
    shutil.copy(SWEEPS / "ablation_si.yaml", empty_cwd / "sweeps" / "ablation_contr.yaml")
    code, out, _ = cli_output(["validate", "ablation_contr"], capsys)
    assert code == 0 and out.startswith("ok  sweeps/ablation_contr.yaml: ablation_si (grid)")
    code, out, _ = cli_output(["specs"], capsys)
    line = next(x for x in out.splitlines() if x.startswith("ablation_contr "))
    assert line.split()[1] == "./sweeps"


def test_specs_shows_a_users_own_table_block(
    empty_cwd: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = cli_output(["new", "mine"], capsys)  # a starter with a table: block
    assert code == 0, err
    code, out, _ = cli_output(["specs"], capsys)
    header = out.splitlines()[0].split()
    row = next(x for x in out.splitlines() if x.startswith("mine ")).split()
    assert row[header.index("table")] == "own", out
    shipped = next(x for x in out.splitlines() if x.startswith("ablation_contr ")).split()
    assert shipped[header.index("table")] == "ablation_contr.csv"


def test_an_unknown_spec_name_is_one_line_listing_the_known_ones(
    empty_cwd: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = cli_output(["run", "ablation_cntr", "--objective", "trivial"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("error: ablation_cntr: no such spec file, and no spec named")
    assert "known: ablation_contr, ablation_methods, ablation_si, benchmark_ms2" in err
    assert files_under(empty_cwd) == set()


# -- 3. data roots and overrides -------------------------------------------------------------


def test_overrides_are_the_study_identity(tmp_path: Path) -> None:
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec())
    plain = Sweep.load(path, profile="synthetic")
    a = Sweep.load(path, profile="synthetic", overrides=UserOverrides(data_roots={"": "/a"}))
    a2 = Sweep.load(path, profile="synthetic", overrides=UserOverrides(data_roots={"": "/a"}))
    b = Sweep.load(path, profile="synthetic", overrides=UserOverrides(data_roots={"": "/b"}))
    assert plain.name == "tiny@synthetic"
    assert a.name == a2.name != b.name and a.name.startswith("tiny@synthetic+")
    assert {str(c.config.data.root) for c in a.resolved_cells()} == {"/a"}
    epochs = Sweep.load(path, overrides=UserOverrides(set={"trainer.max_epochs": 1}))
    assert {c.config.trainer.max_epochs for c in epochs.resolved_cells()} == {1}


def test_a_set_of_a_key_the_cells_vary_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec())
    args = ["run", str(path), "--objective", "trivial", *cli_args(tmp_path)]
    code, _, err = cli_output([*args, "--set", "loss.contrastive.n=30"], capsys)
    assert code == 2
    assert err.startswith(f"error: {path}: --set: loss.contrastive.n: cells[1] sets this key")
    code, _, err = cli_output([*args, "--set", "data.root=/x"], capsys)
    assert code == 2 and "data.root is set with --data-root" in err
    assert not (tmp_path / "optuna.db").exists()


def test_a_worker_with_other_overrides_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec())
    stores = ["--profile", "synthetic", "--objective", "trivial", *cli_args(tmp_path)]
    root = tmp_path / "MS2"
    code, out, _ = cli_output(
        ["run", str(path), *stores, "--workers", "0", "--data-root", str(root)], capsys
    )
    assert code == 0
    (study,) = optuna.get_all_study_names(f"sqlite:///{tmp_path / 'optuna.db'}")
    assert study.startswith("tiny@synthetic+") and study in out
    recorded = optuna.load_study(study_name=study, storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert recorded.user_attrs[schema.STUDY_USER_OVERRIDES] == {
        "set": {},
        "data_root": {"": str(root)},
    }
    for other in ([], ["--data-root", str(tmp_path / "elsewhere")]):
        code, _, err = cli_output(["worker", str(path), *stores, *other], capsys)
        assert code == 2 and err.count("\n") == 1
        assert f"tiny@synthetic was enqueued with --data-root {root} (study {study})" in err
    code, out, _ = cli_output(["worker", str(path), *stores, "--data-root", str(root)], capsys)
    assert code == 0 and "worker done: 3 trial(s), 3 complete" in out


def test_a_plain_data_root_needs_a_spec_of_one_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["validate", "cops_networks", "--profile", "synthetic"]
    code, _, err = cli_output([*args, "--data-root", str(tmp_path)], capsys)
    assert code == 2 and "--data-root: the cells use ms2 and vivid: give each its root" in err
    both = ["--data-root", f"ms2={tmp_path / 'm'}", "--data-root", f"vivid={tmp_path / 'v'}"]
    code, _, err = cli_output([*args, *both], capsys)
    assert code == 0, err


# -- 4. refused up front, and honest outcomes ------------------------------------------------


def _no_stores(root: Path) -> None:
    """Nothing was created in Optuna or MLflow."""
    assert not (root / "optuna.db").exists()
    assert not (root / "mlflow.db").exists()
    assert not (root / "runs").exists()


def test_a_missing_data_root_is_refused_before_anything_is_created(
    empty_cwd: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    imagenet = tmp_path / "imagenet"  # the ImageNet file the paper size names is there
    imagenet.mkdir()
    (imagenet / "resnet18.pth").write_bytes(b"")
    monkeypatch.setenv("COPS_PRETRAINED_DIR", str(imagenet))
    stores = cli_args(tmp_path)
    code, out, err = cli_output(["run", "ablation_contr", *stores], capsys)
    assert code == 2 and out == ""
    (line,) = err.splitlines()  # one problem: eight cells share one data root
    assert line.startswith("error: ")
    assert "data.root: data/MS2 does not exist" in line
    assert "fix: pass --data-root DIR" in line and "--profile synthetic" in line
    _no_stores(tmp_path)


def test_an_incomplete_pseudo_depth_cache_names_the_command_that_fills_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_synthetic(tmp_path / "MS2", preset="ms2", frames=20, size=(32, 64), seed=0)
    cache = root / "pseudo_depth" / "synthetic"
    removed = sorted(p for p in cache.rglob("*.png") if "thermal" in p.parts)[:2]
    for path in removed:
        path.unlink()
    spec = write_spec(tmp_path / "tiny.yaml", tiny_spec())
    args = ["run", str(spec), "--data-root", str(root), "--set", "data.pseudo_model=synthetic"]
    args += ["--set", "data.synthesize=null"]  # the tree stands for a real one
    code, _, err = cli_output([*args, *cli_args(tmp_path)], capsys)
    assert code == 2
    (line,) = err.splitlines()
    assert f"lacks {len(removed)} of" in line
    assert f"fix: run `cops-sweep pseudo-depth {root} --dataset ms2 --model DIR" in line
    _no_stores(tmp_path)


def test_a_failed_cell_makes_run_exit_1_with_its_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = fit_spec(tmp_path)
    spec["base"]["overrides"]["trainer.max_epochs"] = 1
    spec["cells"] = [
        {"label": "ok", "overrides": {}},
        {"label": "bad backbone", "overrides": {"network.options.backbone": "resnet99"}},
    ]
    path = write_spec(tmp_path / "two.yaml", spec)
    code, out, err = cli_output(["run", str(path), *cli_args(tmp_path), "--no-progress"], capsys)
    assert code == 1
    assert "1/2 done" in out and "failed 1" in out
    assert "failed: trial 1 'bad backbone' seed 0: " in out  # status shows the reason too
    lines = err.splitlines()
    assert "failed: 1 cell x seed(s) of this run" in lines
    (reason,) = [x for x in lines if x.startswith("  trial 1 'bad backbone' seed 0: ")]
    assert "resnet99" in reason and reason.endswith("worker-0.log")
    code, out, _ = cli_output(["status", str(path), *cli_args(tmp_path, heartbeat=False)], capsys)
    assert code == 0 and "failed: trial 1 'bad backbone' seed 0: " in out


def test_a_profile_with_no_study_names_the_profiles_the_store_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = {"caption": "tiny", "metrics": ["rmse"], "baseline": {"loss.contrastive.n": 30}}
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec(table=table))
    stores = cli_args(tmp_path, heartbeat=False)
    args = ["run", str(path), "--profile", "synthetic", *cli_args(tmp_path), "--workers", "0"]
    assert cli_output(args, capsys)[0] == 0
    note = (
        f"note: no study tiny@paper in sqlite:///{tmp_path / 'optuna.db'} yet; it holds tiny "
        "with profile synthetic: add --profile synthetic\n"
    )
    for command in ("status", "table"):
        code, _, err = cli_output([command, str(path), *stores], capsys)
        assert code == 0 and err == note, err
        synthetic = [command, str(path), "--profile", "synthetic", *stores]
        code, out, err = cli_output(synthetic, capsys)
        assert code == 0 and "note:" not in err, err
        assert "tiny@synthetic" in out if command == "status" else "| L_base" in out, out
