"""The trained models of a sweep: name one, load it back, and register each study's best.

A model is named by any of:

- a checkpoint file written by training (``.../best.ckpt``);
- an MLflow run id: the trial run's ``checkpoints/best.ckpt`` artifact;
- ``models:/<name>/<version>`` or ``models:/<name>@<alias>``: a version of the model registry,
  whose source run's checkpoint is used.

Whatever the name, the weights come from the checkpoint, read with ``weights_only=True``:
naming a model never runs code from it. (The registered MLflow model itself is a pickled
module, for ``mlflow.pytorch.load_model`` in the user's own process.)

``register_best(sweep)`` runs when a sweep finishes: for each row of the table (each cell
label) the best seed's trial by the objective is logged as an MLflow PyTorch model on its run
and registered as a version of ``registry_name(study)``, with the alias ``cell-<label>``; the
best of all gets the alias ``best`` (a search registers its best trial only). A run already
registered is not registered again.
"""

from __future__ import annotations

import logging
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.errors import ConfigError, TrackingError
from cops.sweep.tracking import open_client

if TYPE_CHECKING:
    import pandas as pd
    from mlflow.tracking import MlflowClient

    from cops.config import TrainConfig
    from cops.inference import DepthCompleter
    from cops.sweep.study import Sweep

__all__ = [
    "CHECKPOINT_ARTIFACT",
    "Registered",
    "ResolvedModel",
    "alias_for",
    "choose_models",
    "load_model",
    "register_best",
    "registry_name",
    "resolve_checkpoint",
    "resolve_model",
]

log = logging.getLogger(__name__)

#: Where a trial run keeps its best checkpoint (``cops.sweep.tracking``).
CHECKPOINT_ARTIFACT = "checkpoints/best.ckpt"
#: The registered model's artifact folder on its run.
MODEL_ARTIFACT = "model"

_RUN_ID = re.compile(r"^[0-9a-f]{32}$")


def registry_name(study: str) -> str:
    """The registered model name of a study: ``ablation_contr@paper`` -> ``ablation_contr-paper``
    (registry names cannot hold ``@``, ``+`` or ``/``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", study).strip("-")


def alias_for(label: str) -> str:
    """The alias of a table row: ``L_base + L_contr (n=60)`` -> ``cell-l_base-l_contr-n-60``."""
    slug = re.sub(r"[^a-z0-9_]+", "-", label.lower()).strip("-")
    return f"cell-{slug}"[:255]


def _client(tracking_uri: str) -> MlflowClient:
    return open_client(tracking_uri)


def _download(client: MlflowClient, run_id: str, cache: Path) -> Path:
    from mlflow.exceptions import MlflowException

    cache.mkdir(parents=True, exist_ok=True)
    try:
        local = client.download_artifacts(run_id, CHECKPOINT_ARTIFACT, str(cache))
    except MlflowException as exc:
        text = " ".join(str(exc.message).split())[:200]
        raise ConfigError(
            f"run {run_id} has no {CHECKPOINT_ARTIFACT} artifact ({text})", field="model"
        ) from None
    return Path(local)


@dataclass(frozen=True)
class ResolvedModel:
    """Where a named model's weights are (``checkpoint``) and the MLflow run that trained it,
    when the name says (a run id or a registry version; a bare file does not)."""

    checkpoint: Path
    run_id: str | None


def resolve_model(model: str, *, tracking_uri: str, cache_dir: Path) -> ResolvedModel:
    """``resolve_checkpoint``, with the run behind the name."""
    path = Path(model).expanduser()
    if path.is_file():
        return ResolvedModel(path, None)
    if model.startswith("models:/"):
        run_id = _registry_run(_client(tracking_uri), model)
        return ResolvedModel(_download(_client(tracking_uri), run_id, cache_dir / run_id), run_id)
    if _RUN_ID.match(model):
        return ResolvedModel(_download(_client(tracking_uri), model, cache_dir / model), model)
    raise ConfigError(
        f"{model!r}: expected a checkpoint file, an MLflow run id, or models:/NAME@ALIAS "
        "(models:/NAME/VERSION)",
        field="model",
    )


def _registry_run(client: MlflowClient, model: str) -> str:
    from mlflow.exceptions import MlflowException

    rest = model.removeprefix("models:/")
    try:
        if "@" in rest:
            name, alias = rest.split("@", 1)
            version = client.get_model_version_by_alias(name, alias)
        else:
            name, _, number = rest.partition("/")
            version = client.get_model_version(name, number)
    except MlflowException as exc:
        text = " ".join(str(exc.message).split())[:200]
        raise ConfigError(f"{model}: not in the model registry ({text})", field="model") from None
    if not version.run_id:
        raise ConfigError(f"{model}: the version has no source run", field="model")
    return str(version.run_id)


def resolve_checkpoint(model: str, *, tracking_uri: str, cache_dir: Path) -> Path:
    """The local checkpoint file that ``model`` names (see the module docstring).

    Downloads go to ``cache_dir``. Raises ``ConfigError`` (field ``model``) for a name that is
    none of the three kinds, or a run or version that has no checkpoint.
    """
    return resolve_model(model, tracking_uri=tracking_uri, cache_dir=cache_dir).checkpoint


def load_model(
    model: str, *, tracking_uri: str | None = None, cache_dir: str | Path | None = None
) -> tuple[DepthCompleter, TrainConfig]:
    """The model that ``model`` names as an ``(image, sparse) -> depth`` module in eval mode,
    and its resolved training config. The tracking URI defaults to ``$MLFLOW_TRACKING_URI``
    or the local ``cops-runs/mlflow.db``."""
    # deferred: torch, and the networks behind it.
    from cops.inference import DepthCompleter, load_checkpoint
    from cops.sweep.storage import default_runs_dir
    from cops.sweep.tracking import default_tracking_uri

    uri = tracking_uri or default_tracking_uri()
    cache = Path(cache_dir) if cache_dir is not None else default_runs_dir() / "models"
    network, cfg = load_checkpoint(resolve_checkpoint(model, tracking_uri=uri, cache_dir=cache))
    return DepthCompleter(network, K=_intrinsics(cfg)).eval(), cfg


def _intrinsics(cfg: TrainConfig) -> Any:
    """The (3, 3) K of the config's first test image, for networks that use intrinsics; None
    when the data is not there (the module then holds the identity)."""
    if cfg.network.name != "bpnet":
        return None
    # deferred: the loaders import OpenCV.
    from cops.data.registry import DATASET_INFO, build_dataset

    info = DATASET_INFO[cfg.data.dataset]
    try:
        ds = build_dataset(
            cfg.data.dataset,
            root=cfg.data.root,
            split=(cfg.data.test_splits or info.test_split_names)[0],
            modality=cfg.data.modality,
        )
        return ds[0]["K"]
    except Exception as exc:  # no data here: the exported K is the identity, say so
        log.warning("bpnet: no test image to take K from (%s); K is the identity", exc)
        return None


@dataclass(frozen=True)
class Registered:
    """One registered version: the row it is the best of, and where it lives."""

    label: str
    run_id: str
    version: str
    aliases: tuple[str, ...]
    new: bool  # False: the run was registered by an earlier call


def register_best(sweep: Sweep) -> list[Registered]:
    """Register the best trial of each table row (see the module docstring); idempotent.

    Raises ``TrackingError`` when the tracking store has no run of a chosen trial.
    """
    metric = sweep.spec.objective.metric
    chosen = choose_models(sweep.results(), metric, minimize=sweep.direction == "minimize")
    if chosen is None:
        return []
    best, overall, why = chosen
    if sweep.is_search:  # a search's rows are its points: only the best one is worth a model
        best = {overall[schema.COL_LABEL]: overall}
    client = _client(sweep.tracking_uri)
    name = registry_name(sweep.name)
    _ensure_registered_model(client, name, sweep)
    out = []
    once = _OnceFilter()  # mlflow.pytorch warns about pickling at every version: say it once
    logging.getLogger("mlflow.pytorch").addFilter(once)
    try:
        for label, row in best.items():
            aliases = [alias_for(label)] + (["best"] if row is overall else [])
            version, new = _version_for(client, name, sweep, row)
            for alias in aliases:
                client.set_registered_model_alias(name, alias, version)
            if row is overall:
                client.update_model_version(name, version, description=why)
            run_id = str(row[schema.COL_RUN_ID])
            out.append(Registered(label, run_id, version, tuple(aliases), new))
    finally:
        logging.getLogger("mlflow.pytorch").removeFilter(once)
    return out


def choose_models(
    frame: pd.DataFrame, metric: str, *, minimize: bool
) -> tuple[dict[str, Mapping[str, Any]], Mapping[str, Any], str] | None:
    """From a sweep's results: each row label's best trial (its seed with the best
    ``metric``), the one ``@best`` holds, and why, in words; None when nothing is COMPLETE.

    ``@best`` is the table's best row by its mean over the seeds (the bold row), and holds
    that row's best seed: the luckiest single seed of another row does not win it.
    """
    if frame.empty or metric not in frame.columns:
        return None
    ok = frame[(frame[schema.COL_STATE] == "COMPLETE") & ~frame[schema.COL_STALE].astype(bool)]
    ok = ok[ok[metric].notna() & ok[schema.COL_RUN_ID].notna()]
    if ok.empty:
        return None
    best: dict[str, Mapping[str, Any]] = {}
    for row in ok.to_dict("records"):
        have = best.get(row[schema.COL_LABEL])
        better = have is None or (
            row[metric] < have[metric] if minimize else row[metric] > have[metric]
        )
        if better:
            best[row[schema.COL_LABEL]] = row
    means = ok.groupby(schema.COL_LABEL, sort=False)[metric].agg(["mean", "std", "count"])
    label = means["mean"].idxmin() if minimize else means["mean"].idxmax()
    top = means.loc[label]
    spread = "" if top["count"] < 2 else f" ± {top['std']:.4g}"
    overall = best[label]
    why = (
        f"@best: {label}, the table's best row by its mean {metric} over {int(top['count'])} "
        f"seed(s) ({top['mean']:.4g}{spread}); this version holds its best seed, "
        f"{overall[schema.COL_SEED]} ({overall[metric]:.4g})"
    )
    return best, overall, why


class _OnceFilter(logging.Filter):
    """Lets each distinct message through once."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if message in self.seen:
            return False
        self.seen.add(message)
        return True


def _ensure_registered_model(client: MlflowClient, name: str, sweep: Sweep) -> None:
    from mlflow.exceptions import MlflowException

    try:
        client.get_registered_model(name)
    except MlflowException:
        client.create_registered_model(
            name,
            tags={schema.TAG_STUDY: sweep.name},
            description=f"The best trained models of {sweep.name}: {sweep.spec.description}",
        )


def _version_for(
    client: MlflowClient, name: str, sweep: Sweep, row: Mapping[str, Any]
) -> tuple[str, bool]:
    run_id = str(row[schema.COL_RUN_ID])
    for version in client.search_model_versions(f"name = '{name}' and run_id = '{run_id}'"):
        return str(version.version), False
    ckpt = sweep.ckpt_dir(str(row[schema.COL_CELL]), int(row[schema.COL_SEED])) / "best.ckpt"
    with tempfile.TemporaryDirectory() as tmp:
        if not ckpt.is_file():
            ckpt = _download(client, run_id, Path(tmp) / "ckpt")
        folder = Path(tmp) / MODEL_ARTIFACT
        _save_mlflow_model(ckpt, folder)
        client.log_artifacts(run_id, str(folder), artifact_path=MODEL_ARTIFACT)
    try:
        run = client.get_run(run_id)
    except Exception as exc:
        raise TrackingError(f"run {run_id} is not in the tracking store ({exc})") from None
    version = client.create_model_version(
        name,
        source=f"{run.info.artifact_uri}/{MODEL_ARTIFACT}",
        run_id=run_id,
        tags={schema.TAG_LABEL: str(row[schema.COL_LABEL])},
        description=f"{row[schema.COL_LABEL]}, seed {row[schema.COL_SEED]}",
    )
    log.info("registered %s version %s (%s)", name, version.version, row[schema.COL_LABEL])
    return str(version.version), True


def _save_mlflow_model(ckpt: Path, folder: Path) -> None:
    """The checkpoint's network as an MLflow PyTorch model, with signature and input example."""
    # deferred: torch, MLflow's model flavours.
    import mlflow.pytorch
    import numpy as np
    import torch
    from mlflow.models import ModelSignature
    from mlflow.types.schema import Schema, TensorSpec

    from cops.inference import DepthCompleter, load_checkpoint

    network, cfg = load_checkpoint(ckpt)
    completer = DepthCompleter(network, K=_intrinsics(cfg)).eval()
    h, w = cfg.data.crop or (64, 160)
    signature = ModelSignature(
        inputs=Schema(
            [
                TensorSpec(np.dtype(np.float32), (-1, 3, -1, -1), "image"),
                TensorSpec(np.dtype(np.float32), (-1, 1, -1, -1), "sparse"),
            ]
        ),
        outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, 1, -1, -1), "depth")]),
    )
    example = {
        "image": np.zeros((1, 3, h, w), dtype=np.float32),
        "sparse": np.zeros((1, 1, h, w), dtype=np.float32),
    }
    with torch.no_grad():
        # pickle: torch.export (pt2) cannot trace every network (data-dependent kNN, sampling).
        mlflow.pytorch.save_model(
            completer,
            str(folder),
            signature=signature,
            input_example=example,
            serialization_format="pickle",
            # Given, not inferred: inference re-imports the model in a subprocess (~50 s here).
            # The pickle names cops's classes: load it where cops is installed.
            pip_requirements=[
                f"torch=={torch.__version__.split('+')[0]}",
                f"numpy=={np.__version__}",
            ],
        )
