"""Evaluate a trained network on any dataset, split, modality, range cap or ground truth.

::

    from cops.evaluate import evaluate
    from cops.inference import load_checkpoint

    network, cfg = load_checkpoint("cops-runs/train/demo/best.ckpt")
    result = evaluate(network, cfg)                  # what training's test loop measured
    result.metrics["test/night/rmse"], result.metrics["test/all/mae"]
    print(result.table())                            # the paper's per-condition table
    result.write_csv("per_image.csv")                # one row per image

Every argument defaults to the training config stored in the checkpoint, so that
``evaluate(network, cfg)`` reproduces ``cops.train.fit``'s test metrics: the same datasets
(``build_dataset`` with the config's stride, thermal options and seed), the same
``MetricAccumulator`` per test split, pooled into ``all``, under the same keys
``test/<condition>/<metric>`` and ``test/all/<metric>``; with ``gt="dense"`` the dense ground
truth of the synthetic sets, under ``test/<condition>/dense/<metric>``. (Training may cap its
test loop with ``trainer.limit_test_batches``; evaluation always reads every image.)

What may differ from training, and what is refused (``ConfigError``, one line):

- ``dataset``: another dataset than the training one is allowed (a cross-dataset
  evaluation, said in ``EvalResult.notes``); it needs its ``root``, and uses that dataset's
  official stride and range unless ``max_depth`` is given.
- ``splits``: any split of the dataset; a test split is keyed by its condition (``night``),
  any other split by its name (``test/val/rmse``).
- ``modality``: only the one the network was trained on (thermal and RGB inputs have their
  own normalisation; a network sees one).
- ``gt="dense"``: only on a tree with dense ground truth (the synthetic sets).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import torch
from torch.utils.data import DataLoader

from cops import schema
from cops.config import TrainConfig
from cops.data.batch import Batch, valid_mask
from cops.data.registry import DATASET_INFO, build_dataset
from cops.data.synth import ensure_synthetic
from cops.errors import ConfigError, DataError
from cops.metrics import MetricAccumulator, per_image_metrics, to_gt_resolution
from cops.networks import DepthNetwork, predict_depth
from cops.viz import write_prediction_panel

__all__ = ["GT_KINDS", "EvalResult", "ImageRow", "evaluate"]

#: The ground truths an evaluation can compare with.
GT_KINDS: tuple[str, ...] = ("semi-dense", "dense")
#: Columns of the per-image CSV, in order.
ROW_FIELDS: tuple[str, ...] = ("frame", "split", "condition", *schema.METRIC_NAMES, "valid_pixels")

_TENSOR_KEYS = ("image", "sparse", "gt", "K", "gt_dense", "gt_native")


@dataclass(frozen=True)
class ImageRow:
    """The metrics of one image (NaN where it has no evaluated pixel, ``valid_pixels`` 0)."""

    frame: str
    split: str
    condition: str
    rmse: float
    mae: float
    irmse: float
    imae: float
    valid_pixels: int


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation measured, and on what.

    Attributes:
        metrics: ``test/<condition>/<metric>`` and ``test/all/<metric>`` (with ``/dense``
            after the condition for ``gt="dense"``), as ``cops.train.fit`` returns them.
        rows: one ``ImageRow`` per image, in loader order.
        conditions: the key of each split (its condition, or the split name), in order.
        cross_dataset: the network was trained on another dataset (``trained_on``).
        notes: facts a reader of the numbers must know (cross-dataset, ...).
        panels: the panel files written.
    """

    metrics: dict[str, float]
    rows: list[ImageRow]
    dataset: str
    root: Path
    splits: tuple[str, ...]
    conditions: tuple[str, ...]
    modality: str
    gt: str
    max_depth: float
    inverse_scale: float
    trained_on: str
    cross_dataset: bool
    notes: tuple[str, ...] = ()
    panels: tuple[Path, ...] = field(default_factory=tuple)

    @property
    def prefix(self) -> str:
        """The suffix after the condition in the metric keys: ``""`` or ``"/dense"``."""
        return "/dense" if self.gt == "dense" else ""

    def value(self, condition: str, metric: str) -> float:
        """One metric of one condition (``all`` = every image pooled); NaN if not measured."""
        return self.metrics.get(f"test/{condition}{self.prefix}/{metric}", math.nan)

    def table(self, *, decimals: int = 3) -> str:
        """The per-condition table in the paper's format, as Markdown: one row per condition
        and an ``Average`` row (the mean over all images), columns RMSE / MAE (m) and
        iRMSE / iMAE (1/km on MS2, 1/m on ViViD); then a line saying what was evaluated."""
        header = [
            "Condition",
            *(
                f"{schema.METRIC_TITLES[m]} ({schema.METRIC_UNITS[m][self.dataset]})"
                for m in schema.METRIC_NAMES
            ),
        ]
        lines = [
            "| " + " | ".join(header) + " |",
            "|:--" + "|--:" * len(schema.METRIC_NAMES) + "|",
        ]
        for label, key in [*((c, c) for c in self.conditions), ("Average", "all")]:
            cells = [_fmt(self.value(key, m), decimals) for m in schema.METRIC_NAMES]
            lines.append("| " + " | ".join([label, *cells]) + " |")
        lines.append("")
        lines.append(self.describe())
        lines.extend(f"Note: {note}" for note in self.notes)
        return "\n".join(lines)

    def describe(self) -> str:
        """One line: dataset, root, splits, modality, GT kind, range and image count."""
        return (
            f"{self.dataset} ({self.modality}) at {self.root}: {', '.join(self.splits)}; "
            f"{self.gt} GT up to {self.max_depth:g} m; {len(self.rows)} images"
        )

    def write_csv(self, path: str | Path) -> Path:
        """The per-image rows as CSV (``ROW_FIELDS`` columns, empty cells for NaN)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(ROW_FIELDS)
            for row in self.rows:
                values = [getattr(row, name) for name in ROW_FIELDS]
                writer.writerow(
                    ["" if isinstance(v, float) and math.isnan(v) else v for v in values]
                )
        return path


def _fmt(value: float, decimals: int) -> str:
    return "—" if not math.isfinite(value) else f"{value:.{decimals}f}"


@dataclass(frozen=True)
class _Plan:
    dataset: str
    root: Path
    splits: tuple[str, ...]
    keys: tuple[str, ...]
    modality: str
    max_depth: float
    inverse_scale: float
    sample_step: int | None
    cross: bool


def _plan(
    cfg: TrainConfig,
    *,
    dataset: str | None,
    root: str | Path | None,
    splits: Sequence[str] | None,
    modality: str | None,
    max_depth: float | None,
    gt: str,
) -> _Plan:
    if gt not in GT_KINDS:
        raise ConfigError(f"expected one of {list(GT_KINDS)}, got {gt!r}", field="gt")
    trained = cfg.data.dataset
    name = dataset or trained
    if name not in DATASET_INFO:
        raise ConfigError(
            f"unknown dataset {name!r}; expected one of {sorted(DATASET_INFO)}", field="dataset"
        )
    info = DATASET_INFO[name]
    cross = name != trained
    if modality is not None and modality != cfg.data.modality:
        raise ConfigError(
            f"the network was trained on {cfg.data.modality} images and cannot read "
            f"{modality} ones (input channels and normalisation differ); evaluate it on "
            f"{cfg.data.modality}",
            field="modality",
        )
    if root is None and cross:
        raise ConfigError(
            f"the network was trained on {trained}; give the {name} dataset root to "
            "evaluate it there",
            field="data_root",
        )
    where = Path(root) if root is not None else Path(cfg.data.root)
    if splits:
        chosen = tuple(dict.fromkeys(splits))
        bad = [s for s in chosen if s not in info.splits]
        if bad:
            raise ConfigError(
                f"{name} has no split {bad[0]!r}; expected some of {list(info.splits)}",
                field="split",
            )
    elif not cross and cfg.data.test_splits:
        chosen = tuple(cfg.data.test_splits)
    else:
        chosen = info.test_split_names
    tests = dict(info.test_splits)
    keys = tuple(tests.get(s, s) for s in chosen)
    if max_depth is not None and not max_depth > 0:
        raise ConfigError(
            f"expected a positive range in metres, got {max_depth}", field="max_depth"
        )
    cap = max_depth or (None if cross else cfg.data.max_depth) or info.max_depth
    return _Plan(
        dataset=name,
        root=where,
        splits=chosen,
        keys=keys,
        modality=cfg.data.modality,
        max_depth=float(cap),
        inverse_scale=info.inverse_scale,
        sample_step=None if cross else cfg.data.sample_step,
        cross=cross,
    )


def _to_device(batch: dict[str, Any], device: torch.device) -> Batch:
    out = dict(batch)
    for key in _TENSOR_KEYS:
        if key in out:
            out[key] = out[key].to(device)
    return cast("Batch", out)


def _one(batch: Batch, i: int, target: torch.Tensor) -> Batch:
    """Sample ``i`` of a batch as a batch of one, with ``target`` as its ``gt``."""
    one = {k: batch[k][i : i + 1] for k in ("image", "sparse")}
    return cast(
        "Batch",
        {
            **one,
            "gt": target[i : i + 1],
            "condition": [batch["condition"][i]],
            "frame": [batch["frame"][i]],
        },
    )


def evaluate(
    network: DepthNetwork,
    cfg: TrainConfig,
    *,
    dataset: str | None = None,
    root: str | Path | None = None,
    splits: Sequence[str] | None = None,
    modality: str | None = None,
    max_depth: float | None = None,
    gt: Literal["semi-dense", "dense"] | str = "semi-dense",
    batch_size: int | None = None,
    device: str | torch.device = "cpu",
    panels_dir: str | Path | None = None,
    panels_per_condition: int = 3,
    num_workers: int = 0,
    flip: bool | None = None,
) -> EvalResult:
    """Evaluate ``network`` (trained with ``cfg``) and return every metric and per-image row.

    Args:
        network: the trained network (``cops.inference.load_checkpoint``); moved to
            ``device`` and put in eval mode.
        cfg: its training config (the checkpoint's); every default below comes from it.
        dataset: ``ms2`` or ``vivid``; default the training dataset.
        root: the dataset root; default ``cfg.data.root`` (a synthetic set the config
            describes is written there first if missing, as training does).
        splits: splits to evaluate; default the config's test splits (or the dataset's).
        modality: must be the training modality (else ``ConfigError``).
        max_depth: evaluation range in metres; default the config's or the dataset's.
        gt: ``semi-dense`` (the dataset's GT) or ``dense`` (synthetic sets' dense GT).
        batch_size: images per forward pass; default the config's ``eval_batch_size``, what
            training's test loop used (metrics are per image, so another size changes them
            only by float32 rounding of the per-batch sums).
        device: where the network runs.
        panels_dir: write ``<panels_dir>/<condition>/<sequence>_<frame>.png`` panels
            (image | sparse | prediction | GT | error) of the first ``panels_per_condition``
            images of each split.
        num_workers: DataLoader workers.
        flip: test-time flip augmentation (``cops.networks.predict_depth``); default the
            config's ``network.test_flip``, what training's test loop used (None there: the
            network's official test setting).

    Raises:
        ConfigError: what is asked does not fit the network, or the data has no dense GT.
        DataError: a dataset file is missing or malformed.
    """
    plan = _plan(
        cfg,
        dataset=dataset,
        root=root,
        splits=splits,
        modality=modality,
        max_depth=max_depth,
        gt=gt,
    )
    dense = gt == "dense"
    synth = cfg.data.synthesize
    if not plan.cross and synth is not None and plan.root == Path(cfg.data.root):
        ensure_synthetic(plan.root, synth)
    datasets = [
        build_dataset(
            plan.dataset,
            root=plan.root,
            split=split,
            modality=plan.modality,
            sample_step=plan.sample_step,
            crop=None,
            augment=False,
            pseudo_dir=None,
            seed=cfg.seed,
            thermal_clip=cfg.data.thermal_clip,
            thermal_rearrange=cfg.data.thermal_rearrange,
            rgb_norm=cfg.data.rgb_norm,
            eval_resolution=cfg.data.eval_resolution,
        )
        for split in plan.splits
    ]
    if dense:
        for split, ds in zip(plan.splits, datasets, strict=True):
            if "gt_dense" not in ds[0]:
                raise ConfigError(
                    f"{plan.root}: split {split} has no dense ground truth (only the "
                    "synthetic sets write one); evaluate against the semi-dense GT",
                    field="gt",
                )
    dev = torch.device(device)
    network = network.to(dev).eval()
    flip = cfg.network.test_flip if flip is None else flip
    accs: dict[str, MetricAccumulator] = {}
    rows: list[ImageRow] = []
    panels: list[Path] = []
    panel_root = Path(panels_dir) if panels_dir is not None else None
    with torch.inference_mode():
        for split, key, ds in zip(plan.splits, plan.keys, datasets, strict=True):
            acc = accs[key] = MetricAccumulator(
                max_depth=plan.max_depth, inverse_scale=plan.inverse_scale
            )
            size = batch_size or cfg.data.eval_batch_size
            loader = DataLoader(ds, batch_size=size, num_workers=num_workers)
            drawn = 0
            for raw in loader:
                batch = _to_device(raw, dev)
                if dense and "gt_dense" not in batch:
                    raise DataError(
                        f"{plan.root}: frame {batch['frame'][0]} of split {split} has no "
                        "dense ground truth"
                    )
                # The semi-dense GT as stored (ViViD's unresized depth): the prediction is
                # upsampled to it (docs/datasets.md §6).
                native = batch.get("gt_native", batch["gt"])
                target = batch["gt_dense"] if dense else native
                pred = predict_depth(network, batch, flip=flip)
                acc.update(pred, target)
                values, _ = per_image_metrics(
                    to_gt_resolution(pred, target),
                    target,
                    max_depth=plan.max_depth,
                    inverse_scale=plan.inverse_scale,
                )
                mask = valid_mask(target) & (target <= plan.max_depth)
                counts = mask.flatten(1).sum(1).tolist()
                table = {m: values[m].tolist() for m in schema.METRIC_NAMES}
                for i, frame in enumerate(batch["frame"]):
                    rows.append(
                        ImageRow(
                            frame=frame,
                            split=split,
                            condition=key,
                            rmse=float(table["rmse"][i]),
                            mae=float(table["mae"][i]),
                            irmse=float(table["irmse"][i]),
                            imae=float(table["imae"][i]),
                            valid_pixels=int(counts[i]),
                        )
                    )
                    if panel_root is not None and drawn < panels_per_condition:
                        drawn += 1
                        path = panel_root / key / f"{frame.replace('/', '_')}.png"
                        one = _one(batch, i, batch["gt_dense"] if dense else batch["gt"])
                        write_prediction_panel(path, one, pred[i : i + 1], max_depth=plan.max_depth)
                        panels.append(path)
    metrics = _results(accs, suffix="/dense" if dense else "")
    notes: list[str] = []
    if plan.cross:
        notes.append(
            f"cross-dataset: the network was trained on {cfg.data.dataset} "
            f"({cfg.data.root}) and is evaluated on {plan.dataset}"
        )
    return EvalResult(
        metrics=metrics,
        rows=rows,
        dataset=plan.dataset,
        root=plan.root,
        splits=plan.splits,
        conditions=plan.keys,
        modality=plan.modality,
        gt=gt,
        max_depth=plan.max_depth,
        inverse_scale=plan.inverse_scale,
        trained_on=cfg.data.dataset,
        cross_dataset=plan.cross,
        notes=tuple(notes),
        panels=tuple(panels),
    )


def _results(accs: dict[str, MetricAccumulator], *, suffix: str) -> dict[str, float]:
    """The keys of ``CopsModule.on_test_epoch_end``: per split, then every image pooled."""
    out: dict[str, float] = {}
    seen = [acc for acc in accs.values() if acc.count > 0]
    for key, acc in accs.items():
        if acc.count == 0:
            continue
        for metric, value in acc.compute().items():
            out[f"test/{key}{suffix}/{metric}"] = float(value)
    if seen:
        for metric, value in MetricAccumulator.pool(seen).compute().items():
            out[f"test/all{suffix}/{metric}"] = float(value)
    return dict(sorted(out.items()))
