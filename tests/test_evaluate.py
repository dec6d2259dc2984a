"""``cops.evaluate`` and ``cops-sweep eval`` on a really trained model (a sweep trial):
the evaluation reproduces what training's test loop measured, by file and by run id, and
records itself as a child run of the model's run."""

from __future__ import annotations

import csv
import re
import shutil
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from cops import schema
from cops.config import SynthSpec, TrainConfig
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import ensure_synthetic
from cops.errors import ConfigError
from cops.evaluate import evaluate
from cops.inference import load_checkpoint
from cops.networks import DepthNetwork
from tests.helpers.cli import cli_output, one_line_error, run_cli
from tests.helpers.trained import TrainedTrial

pytestmark = pytest.mark.usefixtures("no_inherited_stores")


def _test_images(trial: TrainedTrial) -> list[str]:
    """Every test frame the training's test loop read, in loader order."""
    step = load_checkpoint(trial.checkpoint)[1].data.sample_step
    frames: list[str] = []
    for split in DATASET_INFO["ms2"].test_split_names:
        ds = build_dataset("ms2", root=trial.data_root, split=split, sample_step=step)
        frames.extend(ref.key for ref in ds.refs)
    return frames


def _approx(expected: dict[str, float]) -> object:
    return pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_evaluate_reproduces_the_metrics_training_logged(
    trial: TrainedTrial, model: tuple[DepthNetwork, TrainConfig]
) -> None:
    network, cfg = model
    assert trial.test_metrics and trial.dense_metrics
    result = evaluate(network, cfg)
    assert set(result.metrics) == set(trial.test_metrics)
    assert result.metrics == _approx(trial.test_metrics)
    assert [r.frame for r in result.rows] == _test_images(trial)
    assert result.conditions == ("day", "night", "rain") and not result.cross_dataset
    # Another batch size changes only the float32 rounding of the convolutions and the
    # per-batch sums: every metric over the same pixels keeps 1e-5, which also proves the
    # same images and pixels were scored. The inverse metrics of this barely trained model
    # reach 1e5 1/km (its predictions come within millimetres of zero), where 1/d turns that
    # rounding of d into relative differences measured from 2.4e-5 to 1.7e-4 over trainings
    # (training is not bit-reproducible on CPU); they get 1e-3. (At one batch size they are
    # checked at 1e-5 above.)
    dense = evaluate(network, cfg, gt="dense", batch_size=1)
    assert set(dense.metrics) == set(trial.dense_metrics)
    inverse = {k for k in dense.metrics if k.rsplit("/", 1)[-1] in ("irmse", "imae")}
    assert {k: v for k, v in dense.metrics.items() if k not in inverse} == _approx(
        {k: v for k, v in trial.dense_metrics.items() if k not in inverse}
    )
    assert {k: dense.metrics[k] for k in inverse} == pytest.approx(
        {k: trial.dense_metrics[k] for k in inverse}, rel=1e-3
    )
    # The pooled Average is the mean over images of the per-image rows.
    rmse = [r.rmse for r in dense.rows if r.valid_pixels > 0]
    assert sum(rmse) / len(rmse) == pytest.approx(dense.metrics["test/all/dense/rmse"], rel=1e-5)


def test_cli_eval_prints_the_table_and_writes_rows_and_panels(
    trial: TrainedTrial, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    args = ["eval", str(trial.checkpoint), "--out", str(out), "--runs-dir", str(tmp_path)]
    code, stdout, _ = cli_output(args, capsys)
    assert code == 0, stdout
    assert "| Condition | RMSE (m) | MAE (m) | iRMSE (1/km) | iMAE (1/km) |" in stdout
    rows = _table(stdout)
    assert list(rows) == ["day", "night", "rain", "Average"]
    for cond, key in [("day", "day"), ("night", "night"), ("rain", "rain"), ("Average", "all")]:
        want = [f"{trial.metrics[f'test/{key}/{m}']:.3f}" for m in schema.METRIC_NAMES]
        assert rows[cond] == want
    with (out / "per_image.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert [r["frame"] for r in table] == _test_images(trial)
    assert {r["condition"] for r in table} == {"day", "night", "rain"}
    assert all(int(r["valid_pixels"]) > 0 and float(r["rmse"]) > 0 for r in table)
    panels = sorted(p.relative_to(out / "panels").parts[0] for p in (out / "panels").rglob("*.png"))
    assert set(panels) == {"day", "night", "rain"} and len(panels) <= 9
    assert (out / "table.md").read_text().startswith("| Condition |")


def test_cli_eval_by_run_id_logs_a_child_run_of_the_models_run(
    trial: TrainedTrial, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval-dense"
    stores = ["--tracking-uri", trial.tracking_uri, "--runs-dir", str(tmp_path)]
    args = ["eval", trial.run_id, "--gt", "dense", "--out", str(out), "--log", *stores]
    code, stdout, err = cli_output(args, capsys)
    assert code == 0, err
    match = re.search(r"logged: run ([0-9a-f]{32}) \(child of ([0-9a-f]{32})\)", stdout)
    assert match and match[2] == trial.run_id, stdout
    client = MlflowClient(tracking_uri=trial.tracking_uri)
    child = client.get_run(match[1])
    tags = child.data.tags
    assert tags["mlflow.parentRunId"] == trial.run_id
    assert tags[schema.TAG_ROLE] == "eval" and child.info.status == "FINISHED"
    assert (tags["cops.eval.dataset"], tags["cops.eval.gt"]) == ("ms2", "dense")
    assert tags["cops.eval.splits"] == "test_day,test_night,test_rain"
    assert tags["cops.eval.max_depth"] == "80"
    assert Path(tags["cops.eval.root"]) == trial.data_root
    parent = client.get_run(trial.run_id)
    assert child.info.experiment_id == parent.info.experiment_id
    # The logged metrics are the printed ones, and fit's.
    assert child.data.metrics == _approx(trial.dense_metrics)
    rows = _table(stdout)
    for cond, key in [("night", "night"), ("Average", "all")]:
        want = [f"{child.data.metrics[f'test/{key}/dense/{m}']:.3f}" for m in schema.METRIC_NAMES]
        assert rows[cond] == want
    for key in child.data.metrics:  # logged once
        assert len(client.get_metric_history(child.info.run_id, key)) == 1
    artifacts = {a.path for a in client.list_artifacts(child.info.run_id)}
    assert {"per_image.csv", "table.md", "panels"} <= artifacts


def test_a_mismatch_is_one_error_line(
    trial: TrainedTrial, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["eval", str(trial.checkpoint), "--runs-dir", str(tmp_path), "--out", str(tmp_path)]
    assert run_cli(*base, "--modality", "rgb") == 2
    one_line_error(capsys, "modality", "trained on thermal", "rgb")
    assert run_cli(*base, "--log") == 2
    one_line_error(capsys, "--log", "checkpoint file")
    assert run_cli(*base, "--dataset", "vivid") == 2
    one_line_error(capsys, "--data-root", "trained on ms2")
    assert run_cli(*base, "--split", "test_fog") == 2
    one_line_error(capsys, "test_fog")
    assert not (tmp_path / "per_image.csv").exists()


def test_dense_gt_is_refused_on_a_tree_without_one(
    trial: TrainedTrial, model: tuple[DepthNetwork, TrainConfig], tmp_path: Path
) -> None:
    network, cfg = model
    root = tmp_path / "no-dense"
    shutil.copytree(trial.data_root, root, ignore=shutil.ignore_patterns("pseudo_depth"))
    for folder in root.glob("proj_depth/*/*/depth_dense"):
        shutil.rmtree(folder)
    with pytest.raises(ConfigError, match="no dense ground truth") as info:
        evaluate(network, cfg, root=root, gt="dense")
    assert "\n" not in str(info.value)
    # The semi-dense GT of the copy is the original's: the same numbers, one split.
    night = evaluate(network, cfg, root=root, splits=["test_night"], max_depth=40.0)
    assert night.conditions == ("night",) and night.max_depth == 40.0
    keys = {f"test/{c}/{m}" for c in ("night", "all") for m in schema.METRIC_NAMES}
    assert set(night.metrics) == keys
    same = evaluate(network, cfg, splits=["test_night"], max_depth=40.0)
    assert night.metrics == same.metrics
    assert [r.valid_pixels for r in night.rows] == [r.valid_pixels for r in same.rows]
    full = evaluate(network, cfg, splits=["test_night"])
    assert sum(r.valid_pixels for r in night.rows) < sum(r.valid_pixels for r in full.rows)


def _table(stdout: str) -> dict[str, list[str]]:
    """The printed Markdown table's body: condition -> its four cells."""
    out = {}
    for line in stdout.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0] not in ("Condition", ":--"):
            out[cells[0]] = cells[1:]
    return out


def test_another_dataset_is_a_cross_dataset_evaluation(
    model: tuple[DepthNetwork, TrainConfig], tmp_path: Path
) -> None:
    network, cfg = model
    root = tmp_path / "vivid"
    ensure_synthetic(root, SynthSpec(preset="vivid", frames=10, size=(32, 40), seed=0))
    result = evaluate(network, cfg, dataset="vivid", root=root, gt="dense")
    assert result.cross_dataset and result.trained_on == "ms2"
    assert (result.max_depth, result.inverse_scale) == (10.0, 1.0)
    assert result.conditions == ("bright", "dark")
    assert set(result.metrics) == {
        f"test/{c}/dense/{m}" for c in ("bright", "dark", "all") for m in schema.METRIC_NAMES
    }
    table = result.table()
    assert "| iRMSE (1/m) |" in table and "cross-dataset: the network was trained on ms2" in table
