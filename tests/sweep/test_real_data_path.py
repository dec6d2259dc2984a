"""The user's path on their own data, end to end through ``cops-sweep``, with no mocks.

A tree in the real MS2 layout at an absolute path outside the repository, with no synthetic
marker and no emulated pseudo-depth (as a download looks); its pseudo-depth written by the real
provider (a tiny random Depth Anything) under the cache id the paper profile reads; then the
shipped ``ablation_contr`` spec by name under the paper profile: refused without a data root
(nothing created), preflighted, run to the end with ``--data-root`` and ``--set`` only, and a
worker with other options refused.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch

from cops import schema
from cops.cli._options import user_overrides
from cops.config import resolve_config
from cops.data.io import read_depth_png
from cops.data.pseudo import cache_path
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import MARKER, PSEUDO_MODEL_ID, write_synthetic
from tests.helpers.cli import cli_output, files_under, run_cli
from tests.helpers.models import tiny_depth_anything
from tests.helpers.specs import cli_args

SPEC = "ablation_contr"  # by name: the shipped spec (the working directory has no sweeps/)
CELLS = 8
FRAMES = 24  # train 16 frames; val and each test split 2 (1 sample at the paper's strides)
SIZE = (32, 64)  # thermal (H, W)
#: The paper preset's pseudo-depth cache: ``<root>/pseudo_depth/<data.pseudo_model>``.
MODEL_ID = resolve_config("paper").data.pseudo_model
#: The paper profile scaled down to seconds on a CPU, through ``--set`` only.
SETS = (
    "trainer.max_epochs=1",
    "network.size=tiny",
    "data.crop=[32,64]",
    "data.batch_size=2",
    "data.num_workers=0",
    "trainer.limit_train_batches=2",
    "trainer.limit_val_batches=1",
    "trainer.limit_test_batches=1",
)
SET_ARGS = [arg for text in SETS for arg in ("--set", text)]
STORE_VARS = ("COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR", "COPS_DATA_ROOT")


@pytest.fixture(scope="module")
def real_ms2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MS2 tree as a user's download looks, plus the provider's pseudo-depth cache."""
    root = write_synthetic(
        tmp_path_factory.mktemp("datasets") / "MS2", preset="ms2", frames=FRAMES, size=SIZE
    )
    (root / MARKER).unlink()
    shutil.rmtree(root / "pseudo_depth" / PSEUDO_MODEL_ID)
    assert root.is_absolute() and not list((root / "pseudo_depth").iterdir())

    # Weights drawn wider than transformers' default (0.02, which gives a flat 40 m): depths
    # of 35-41 m, a dozen 0.5 m pseudo-classes per frame for the contrastive cells to use.
    torch.manual_seed(0)
    model = tiny_depth_anything(
        tmp_path_factory.mktemp("models") / "Depth-Anything-V2-Tiny-hf", initializer_range=0.2
    )
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = run_cli(
            "pseudo-depth",
            str(root),
            "--dataset",
            "ms2",
            "--model",
            str(model),
            "--model-id",
            MODEL_ID,
            "--input-size",
            "32",
        )
    cache = root / "pseudo_depth" / MODEL_ID
    assert code == 0, out.getvalue()
    assert f"{cache}: computed {FRAMES} frames, 0 already cached" in out.getvalue()
    frames = {
        ref.key
        for split in DATASET_INFO["ms2"].splits
        for ref in build_dataset("ms2", root=root, split=split).all_refs
    }
    assert len(frames) == FRAMES
    depths = [read_depth_png(cache_path(cache, key, "thermal")) for key in sorted(frames)]
    assert all(d.shape == SIZE and d.min() > 30 and len(np.unique(d // 0.5)) > 2 for d in depths)
    assert sorted(p.name for p in (root / "pseudo_depth").iterdir()) == [MODEL_ID]
    return root


@pytest.fixture
def user_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working directory (no ./sweeps, no ./data/MS2) and no store or data
    variables inherited from the shell."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    for var in STORE_VARS:
        monkeypatch.delenv(var, raising=False)
    return cwd


def test_without_a_data_root_the_run_is_refused_and_creates_nothing(
    user_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The user has the ImageNet file the paper size names (the preflight checks that it is
    # there; loading one is tests/networks/test_pretrained.py's), so only the root is missing.
    imagenet = tmp_path / "imagenet"
    imagenet.mkdir()
    (imagenet / "resnet18.pth").write_bytes(b"")
    monkeypatch.setenv("COPS_PRETRAINED_DIR", str(imagenet))
    stores = tmp_path / "stores"
    for extra in ([], cli_args(stores)):  # the default stores (./cops-runs), then explicit ones
        code, out, err = cli_output(["run", SPEC, "--workers", "2", *extra], capsys)
        assert code == 2, (out, err)
        lines = err.strip().splitlines()
        assert lines, out
        for line in lines:
            assert line.startswith("error: ") and "--data-root" in line, line
        assert "data.root: data/MS2 does not exist" in err
    assert files_under(user_dir) == set()  # no ./cops-runs, no database
    assert not (stores / "optuna.db").exists()
    assert not (stores / "mlflow.db").exists()
    assert not (stores / "runs").exists()


def test_validate_preflight_prints_the_split_counts(
    real_ms2: Path, user_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    counts = f"ms2 {real_ms2} (thermal): train 15 | val 1 | test_day 1 | test_night 1 | test_rain 1"
    args = ["validate", SPEC, "--preflight", "--data-root", str(real_ms2), *SET_ARGS]
    code, out, err = cli_output([*args, "--profile", "paper"], capsys)
    assert code == 0, err
    assert f"paper ({CELLS} trials: {CELLS} cells x 1 seed)" in out
    assert f"    paper: {counts}" in out.splitlines()
    # Every profile (no --profile): the user's data root is for the paper profile's cells.
    code, out, err = cli_output(args, capsys)
    assert code == 0, err
    assert f"    paper: {counts}" in out.splitlines()
    assert files_under(user_dir) == set()


def test_the_paper_profile_runs_on_a_real_layout(
    real_ms2: Path,
    user_dir: Path,
    tmp_path: Path,
    mlflow_template: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    stores = tmp_path / "stores"
    stores.mkdir()
    shutil.copy(mlflow_template, stores / "mlflow.db")  # skips MLflow's ~70 migrations
    data_before = files_under(real_ms2)
    code, out, err = cli_output(
        [
            "run",
            SPEC,
            "--data-root",
            str(real_ms2),
            *SET_ARGS,
            "--workers",
            "2",
            "--no-progress",
            *cli_args(stores),
        ],
        capsys,
    )
    logs = sorted((stores / "runs" / "logs").rglob("*.log"))
    assert code == 0, (out, err, [p.read_text()[-3000:] for p in logs])

    # The study: named <spec>@<profile>+<hash of the user's options>, which it records.
    user = user_overrides([str(real_ms2)], list(SETS))
    name = f"{SPEC}@paper+{user.key()}"
    assert re.fullmatch(rf"{SPEC}@paper\+[0-9a-f]{{8}}", name)
    storage = f"sqlite:///{stores / 'optuna.db'}"
    assert optuna.get_all_study_names(storage) == [name]
    study = optuna.load_study(study_name=name, storage=storage)
    assert study.user_attrs[schema.STUDY_USER_OVERRIDES] == {
        "set": {
            "trainer.max_epochs": 1,
            "network.size": "tiny",
            "data.crop": [32, 64],
            "data.batch_size": 2,
            "data.num_workers": 0,
            "trainer.limit_train_batches": 2,
            "trainer.limit_val_batches": 1,
            "trainer.limit_test_batches": 1,
        },
        "data_root": {"": str(real_ms2)},
    }
    trials = study.get_trials(deepcopy=False)
    assert [t.state.name for t in trials] == ["COMPLETE"] * CELLS
    assert all(t.value is not None and math.isfinite(t.value) for t in trials)
    # The provider's pseudo-classes reach the contrastive loss: n (samples per class) matters.
    values = {t.user_attrs[schema.ATTR_LABEL]: t.value for t in trials}
    per_n = [values[f"L_base + L_contr (n={n})"] for n in (45, 60, 75, 90)]
    assert len(set(per_n)) == 4, values

    # What was printed: every cell done, and the table.
    assert f"{name} (sqlite:///{stores / 'optuna.db'}): {CELLS}/{CELLS} done" in out
    assert "| Loss objectives  | n   | ψ_max |" in out
    assert "| L_base           |" in out and "| L_base + L_contr | 45  |" in out
    assert f"tables: {stores / 'runs' / 'tables' / name}" in out

    # Each trial trained on the user's root, through the paper profile's loaders and the
    # provider's cache (the contrastive cells need it; nothing else could serve it).
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{stores / 'mlflow.db'}")
    experiment = client.get_experiment_by_name(name)
    assert experiment is not None
    runs = client.search_runs(
        [experiment.experiment_id],
        filter_string=f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_TRIAL}'",
    )
    assert len(runs) == CELLS
    for run in runs:
        params = run.data.params
        assert params["data.root"] == str(real_ms2)
        assert params["data.dataset"] == "ms2" and params["data.pseudo_model"] == MODEL_ID
        assert params["data.synthesize"] == "None" and params["network.size"] == "tiny"
        assert run.data.tags[schema.TAG_STATE] == "COMPLETE"
    assert files_under(real_ms2) == data_before  # training only reads the user's data

    # status and table, given the same options, find the same study.
    same = ["--data-root", str(real_ms2), *SET_ARGS, *cli_args(stores, heartbeat=False)]
    code, out, err = cli_output(["status", SPEC, *same], capsys)
    assert code == 0, err
    assert f"{name} (sqlite:///{stores / 'optuna.db'}): {CELLS}/{CELLS} done" in out
    code, out, err = cli_output(["table", SPEC, *same], capsys)
    assert code == 0, err
    assert "|                  | 60  | 30    |" in out

    # A worker with another data root, or with none, is refused in one line that names the
    # options the sweep was enqueued with.
    other = ["--data-root", str(tmp_path / "elsewhere" / "MS2"), *SET_ARGS]
    for theirs in (other, []):
        code, out, err = cli_output(["worker", SPEC, *theirs, *cli_args(stores)], capsys)
        assert code == 2, (out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), lines
        assert f"{SPEC}@paper was enqueued with --data-root {real_ms2} --set " in lines[0]
        assert f"(study {name})" in lines[0] and "give the same options" in lines[0]
    assert len(study.get_trials(deepcopy=False)) == CELLS  # the refused workers ran nothing

    # The named options can be pasted: the shell gives back the sweep's own overrides.
    named = lines[0].split(" was enqueued with ", 1)[1].split(" (study ", 1)[0]
    words = shlex.split(named)
    assert words[0::2] == ["--data-root"] + ["--set"] * len(SETS), words
    assert user_overrides([words[1]], words[3::2]) == user, named
