"""The trained models of a sweep: name one, load it back, and register each study's best.

A model is named by any of:

- a checkpoint file written by training (``.../best.ckpt``);
- an MLflow run id: the trial run's ``checkpoints/best.ckpt`` artifact;
- ``models:/<name>/<version>`` or ``models:/<name>@<alias>``: a version of the model registry,
  whose source run's checkpoint is used.

Whatever the name, the weights come from the checkpoint, read with ``weights_only=True``:
naming a model never runs code from it. (The registered MLflow model itself is a pickled
module, for ``mlflow.pytorch.load_model`` in the user's own process.)

``register_best(sweep)`` runs when a sweep finishes. For each row of the table (each cell
label) the best seed's trial by the objective is logged as an MLflow 3 *logged model* of its
run (a PyTorch model whose ``MLmodel`` names its ``model_id``, with the run's params, the
trial's ``test/*`` metrics and its label, seed and cell as tags; the experiment's **Models**
tab lists it and the run's **Models** column links it) and registered as a version of
``registry_name(study)`` with the alias ``cell-<label>``, tagged with the label, seed and
objective. ``@best`` is a version of its own, the newest of the registered model: MLflow's
registry list shows the alias of the newest version first (and of one version's aliases the
alphabetically last, so ``cell-*`` beside ``best`` would show first); when ``@best`` moves, or
versions were added after it, its model is registered once more and ``@best`` moved to that
version (the same logged model: nothing is copied). A search registers its best trial only.
A run already registered with its logged model is not registered again; a version registered
before logged models keeps its number and loses its aliases to the new one. docs/models.md
says how a version, its logged model and its run are linked (§2) and why ``@best`` has a
version of its own (§3).
"""

from __future__ import annotations

import contextlib
import logging
import re
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.errors import ConfigError, TrackingError
from cops.sweep.tracking import open_client

if TYPE_CHECKING:
    import pandas as pd
    from mlflow.entities import LoggedModel, LoggedModelOutput, Run
    from mlflow.entities.model_registry import ModelVersion
    from mlflow.models import Model
    from mlflow.tracking import MlflowClient

    from cops.config import TrainConfig
    from cops.inference import DepthCompleter
    from cops.sweep.study import Sweep

__all__ = [
    "BEST_ALIAS",
    "CHECKPOINT_ARTIFACT",
    "Registered",
    "ResolvedModel",
    "alias_for",
    "choose_models",
    "load_model",
    "model_of",
    "register_best",
    "registry_name",
    "resolve_checkpoint",
    "resolve_model",
]

log = logging.getLogger(__name__)

#: Where a trial run keeps its best checkpoint (``cops.sweep.tracking``).
CHECKPOINT_ARTIFACT = "checkpoints/best.ckpt"
#: The folder the MLflow model is saved in before it is logged.
MODEL_ARTIFACT = "model"
#: The alias of the best row's model.
BEST_ALIAS = "best"
#: A logged model's ``model_type``.
MODEL_TYPE = "depth-completion"
#: Tags of a registered version (besides ``cops.label``, ``cops.cell``, ``cops.seed``): the
#: objective's metric and value, and what the version holds: a table row's model
#: (``cell-<label>``) or ``@best``'s.
TAG_OBJECTIVE = "cops.objective"
TAG_OBJECTIVE_VALUE = "cops.objective.value"
TAG_HOLDS = "cops.holds"
HOLDS_ROW = "row"
HOLDS_BEST = "best"

_RUN_ID = re.compile(r"^[0-9a-f]{32}$")
_MODEL_SOURCE = re.compile(r"^models:/([^/@]+)$")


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
    """One table row's registered model: the row, its run and version, and its aliases."""

    label: str
    run_id: str
    version: str  # the row's version, which holds ``cell-<label>``
    aliases: tuple[str, ...]  # ``cell-<label>``, and ``best`` for the best row
    new: bool  # False: the run was registered by an earlier call
    model_id: str = ""  # the logged model both its versions come from
    best_version: str | None = None  # the version ``@best`` is on (the best row only)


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
    rows: dict[str, tuple[ModelVersion, bool]] = {}
    once = _OnceFilter()  # mlflow.pytorch warns about pickling at every model it saves: once
    logging.getLogger("mlflow.pytorch").addFilter(once)
    try:
        for label, row in best.items():
            rows[label] = _row_version(client, name, sweep, row)
    finally:
        logging.getLogger("mlflow.pytorch").removeFilter(once)
    for label, (version, _) in rows.items():
        client.set_registered_model_alias(name, alias_for(label), version.version)
    top = _best_version(client, name, rows[overall[schema.COL_LABEL]][0], why)
    out = []
    for label, (version, new) in rows.items():
        is_best = label == overall[schema.COL_LABEL]
        aliases = (alias_for(label), BEST_ALIAS) if is_best else (alias_for(label),)
        out.append(
            Registered(
                label,
                str(version.run_id),
                str(version.version),
                aliases,
                new,
                model_id=model_of(version) or "",
                best_version=str(top.version) if is_best else None,
            )
        )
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


def _row_version(
    client: MlflowClient, name: str, sweep: Sweep, row: Mapping[str, Any]
) -> tuple[ModelVersion, bool]:
    """The row's registered version: the one registered earlier from the run's logged model,
    else a new one (the model logged first); and whether it is new."""
    run_id = str(row[schema.COL_RUN_ID])
    for version in client.search_model_versions(f"name = '{name}' and run_id = '{run_id}'"):
        if model_of(version) and version.tags.get(TAG_HOLDS) == HOLDS_ROW:
            return version, False
    try:
        run = client.get_run(run_id)
    except Exception as exc:
        raise TrackingError(f"run {run_id} is not in the tracking store ({exc})") from None
    model = _logged_model(client, sweep, run, row)
    tags = _version_tags(row, sweep.spec.objective.metric)
    version = _new_version(client, name, model, tags, HOLDS_ROW, _title(row))
    log.info("registered %s version %s (%s)", name, version.version, row[schema.COL_LABEL])
    return version, True


def _best_version(client: MlflowClient, name: str, row: ModelVersion, why: str) -> ModelVersion:
    """The version ``@best`` is on: the current one while it holds the best row's model and
    is the newest version, else a new version of that model (``@best`` moved to it)."""
    from mlflow.exceptions import MlflowException

    newest = max(int(v.version) for v in client.search_model_versions(f"name = '{name}'"))
    try:
        current = client.get_model_version_by_alias(name, BEST_ALIAS)
    except MlflowException:
        current = None
    if (
        current is not None
        and model_of(current) == model_of(row)
        and current.tags.get(TAG_HOLDS) == HOLDS_BEST
        and int(current.version) == newest
    ):
        if current.description != why:  # the means moved: the reason says so
            client.update_model_version(name, current.version, description=why)
        return current
    model = client.get_logged_model(str(model_of(row)))
    version = _new_version(client, name, model, row.tags, HOLDS_BEST, why)
    client.set_registered_model_alias(name, BEST_ALIAS, version.version)
    if current is not None and current.tags.get(TAG_HOLDS) == HOLDS_BEST:  # say it moved
        was = f"Was @best until version {version.version}. {current.description or ''}"
        client.update_model_version(name, current.version, description=was.strip())
    log.info("@best of %s is version %s (%s)", name, version.version, row.tags[schema.TAG_LABEL])
    return version


def _title(row: Mapping[str, Any]) -> str:
    return f"{row[schema.COL_LABEL]}, seed {row[schema.COL_SEED]}"


def _version_tags(row: Mapping[str, Any], objective: str) -> dict[str, str]:
    """A version's tags: the row it holds (label, cell, seed) and its objective's value."""
    return {
        schema.TAG_LABEL: str(row[schema.COL_LABEL]),
        schema.TAG_CELL: str(row[schema.COL_CELL]),
        schema.TAG_SEED: str(row[schema.COL_SEED]),
        TAG_OBJECTIVE: objective,
        TAG_OBJECTIVE_VALUE: f"{float(row[objective]):.6g}",
    }


def model_of(version: ModelVersion) -> str | None:
    """The id of the logged model a registered version comes from: its source is
    ``models:/<model_id>`` (MLflow's SQL registry keeps no ``model_id`` of its own; its UI
    reads the source the same way, for the version's "Source model" link)."""
    found = _MODEL_SOURCE.match(version.source or "")
    return version.model_id or (found.group(1) if found else None)


def _new_version(
    client: MlflowClient,
    name: str,
    model: LoggedModel,
    tags: Mapping[str, Any],
    holds: str,
    description: str,
) -> ModelVersion:
    """A new version of ``name`` from the logged model, linked both ways: the version's source
    is ``models:/<model_id>`` and the model lists the version (``mlflow.modelVersions``,
    which MLflow's server sets itself and its client does not)."""
    import json

    from mlflow.utils.mlflow_tags import MLFLOW_MODEL_VERSIONS

    with _global_tracking_uri(client):
        version = client.create_model_version(
            name,
            source=f"models:/{model.model_id}",
            run_id=model.source_run_id,
            model_id=model.model_id,
            tags={**{k: v for k, v in tags.items() if k != TAG_HOLDS}, TAG_HOLDS: holds},
            description=description,
        )
    listed = json.loads(
        client.get_logged_model(model.model_id).tags.get(MLFLOW_MODEL_VERSIONS) or "[]"
    )
    entry = {"name": name, "version": int(version.version)}  # as MLflow's server writes it
    if entry not in listed:
        client.set_logged_model_tags(
            model.model_id, {MLFLOW_MODEL_VERSIONS: json.dumps([*listed, entry])}
        )
    return version


@contextlib.contextmanager
def _global_tracking_uri(client: MlflowClient) -> Iterator[None]:
    """MLflow's process-wide tracking URI set to the client's for the block, then put back,
    with ``$MLFLOW_TRACKING_URI`` (which MLflow's setter writes, and unsets for None).

    MLflow's SQL registry resolves a ``models:/<model_id>`` source through a client on the
    process-wide URI, not the one the registering client was made with.
    """
    import os

    import mlflow
    from mlflow.tracking._tracking_service import utils

    before, env = getattr(utils, "_tracking_uri", None), os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(client.tracking_uri)
    try:
        yield
    finally:
        mlflow.set_tracking_uri(before)  # type: ignore[arg-type]  # None: unset again
        if env is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = env


def _logged_model(
    client: MlflowClient, sweep: Sweep, run: Run, row: Mapping[str, Any]
) -> LoggedModel:
    """The run's READY logged model, else one logged now from the trial's checkpoint."""
    from mlflow.entities import LoggedModelStatus

    found = client.search_logged_models(
        [run.info.experiment_id],
        filter_string=(
            f"source_run_id = '{run.info.run_id}' AND status = 'READY' "
            f"AND tags.`{schema.TAG_STUDY}` = '{sweep.name}'"
        ),
    )
    if found:
        return found[0]
    tags = _version_tags(row, sweep.spec.objective.metric)
    model = client.create_logged_model(
        run.info.experiment_id,
        name=_model_name(row),
        source_run_id=run.info.run_id,
        params=dict(run.data.params),  # as MLflow's own log_model does: the run's params
        tags={schema.TAG_STUDY: sweep.name, **tags},
        model_type=MODEL_TYPE,
    )
    try:
        _log_model_files(client, sweep, run, row, model)
        client.log_outputs(run.info.run_id, [_output(model.model_id)])
        _link_test_metrics(client, run, model.model_id)
    except BaseException:
        client.finalize_logged_model(model.model_id, LoggedModelStatus.FAILED)
        raise
    return client.finalize_logged_model(model.model_id, LoggedModelStatus.READY)


def _model_name(row: Mapping[str, Any]) -> str:
    """``L_base + L_contr (n=60) s0``: a logged model's name holds no ``/ : . % " '``."""
    return re.sub(r"[/:.%\"']", "_", f"{row[schema.COL_LABEL]} s{row[schema.COL_SEED]}")


def _output(model_id: str) -> LoggedModelOutput:
    from mlflow.entities import LoggedModelOutput

    return LoggedModelOutput(model_id, step=0)


def _log_model_files(
    client: MlflowClient, sweep: Sweep, run: Run, row: Mapping[str, Any], model: LoggedModel
) -> None:
    """The checkpoint's network saved as the logged model's MLflow PyTorch model."""
    from mlflow.models import Model

    ckpt = sweep.ckpt_dir(str(row[schema.COL_CELL]), int(row[schema.COL_SEED])) / "best.ckpt"
    with tempfile.TemporaryDirectory() as tmp:
        if not ckpt.is_file():
            ckpt = _download(client, run.info.run_id, Path(tmp) / "ckpt")
        folder = Path(tmp) / MODEL_ARTIFACT
        # The MLmodel file names its logged model, as mlflow.pytorch.log_model writes it.
        meta = Model(
            artifact_path=model.artifact_location,
            run_id=run.info.run_id,
            model_uuid=model.model_id,
            model_id=model.model_id,
        )
        _save_mlflow_model(ckpt, folder, meta)
        client.log_model_artifacts(model.model_id, str(folder))


def _link_test_metrics(client: MlflowClient, run: Run, model_id: str) -> None:
    """The trial's ``test/*`` metrics, as the model's: each key's last point logged again
    with the model's id. The point is the run's own (its time, step and value), so the run's
    history gains nothing (MLflow keeps one row per point)."""
    from mlflow.entities import Metric

    points = []
    for key in sorted(k for k in run.data.metrics if k.startswith("test/")):
        history = client.get_metric_history(run.info.run_id, key)
        if history:
            p = history[-1]
            points.append(
                Metric(
                    p.key, p.value, p.timestamp, p.step, model_id=model_id, run_id=run.info.run_id
                )
            )
    for i in range(0, len(points), 1000):  # MLflow's LogBatch limit
        client.log_batch(run.info.run_id, metrics=points[i : i + 1000])


def _save_mlflow_model(ckpt: Path, folder: Path, meta: Model) -> None:
    """The checkpoint's network as an MLflow PyTorch model, with signature and input example;
    ``meta`` is its ``MLmodel`` (the logged model's id and run)."""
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
            mlflow_model=meta,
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
