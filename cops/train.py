"""Training: the COPS LightningModule (glue over ``cops.losses``) and ``fit(cfg)``.

``fit`` is the single seam used by the CLI (``cops-sweep train``), the sweeps and the tests::

    from cops.config import resolve_config
    from cops.train import fit

    metrics = fit(resolve_config("synthetic"), ckpt_dir="cops-runs/train/demo")
    metrics["test/night/rmse"], metrics["test/all/mae"]

The total loss (docs/method.md §7, paper eq. 11-12) is ``L_base + w_pseudo * L_pseudo`` with
``L_pseudo = beta * L_SI + (1 - beta) * L_contr`` when both terms are enabled (stage-wise:
``beta`` is 1 in the first half of the epochs, 0 after), and the one enabled term otherwise.
COPS's projection head (a 1x1 conv on the network's guidance feature) exists only here, in
training; ``CopsModule.network`` is the exported model, with no extra inference cost.

At GPU scale (``trainer.*``): ``precision: bf16-mixed`` / ``16-mixed`` runs the network under
autocast while the losses and metrics work in float32; ``channels_last`` puts the network and
its image inputs in NHWC; ``strategy: ddp`` with ``devices: N`` trains one run on N devices,
each rank a spawned process (so it runs inside a sweep worker, which Lightning's re-launching
``ddp`` would start again; a forked rank inherits the parent's OpenMP pool and crashed with
SIGSEGV once the parent had run torch, as a worker has after its first trial). Only rank 0
logs and writes checkpoints and panels. A network that may leave parameters out of a training
step (``DepthNetwork.may_skip_parameters``: DySPN's stochastic depth) gets DDP's search for
unused parameters. Test metrics are exact under DDP: each rank keeps its images' metrics keyed
by frame, the ranks' records are gathered, the duplicates that the distributed sampler pads a
shard with are dropped, and only then is the mean over images taken, so the result is the
single-process one.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.loggers import Logger, MLFlowLogger
from torch import Tensor, nn

from cops.config import TrainConfig, needs_pseudo
from cops.data.batch import Batch
from cops.data.module import CopsDataModule
from cops.errors import ConfigError
from cops.losses import base_loss, contrastive_loss, pseudo_weights, scale_invariant_loss
from cops.metrics import MetricAccumulator
from cops.networks import DepthNetwork, NetOutput, build_network, predict_depth
from cops.networks.pretrained import REPORT_ARTIFACT
from cops.networks.testtime import TEST_TIME_ARTIFACT, resolve_flip
from cops.schema import METRIC_NAMES
from cops.viz import write_prediction_panel

__all__ = [
    "ChannelsLast",
    "CopsModule",
    "EMACallback",
    "NonFiniteLossError",
    "fit",
    "needs_pseudo",
    "record_network",
]


class NonFiniteLossError(RuntimeError):
    """A loss term became NaN or infinite: training stops instead of continuing silently."""


class CopsModule(pl.LightningModule):
    """A depth-completion network trained with ``L_base`` and the COPS pseudo-depth terms.

    Args:
        cfg: the fully resolved training config.
        max_depth: evaluation range in metres (MS2 80, ViViD 10).
        inverse_scale: 1000 for iRMSE/iMAE in 1/km (MS2), 1 for 1/m (ViViD).
        test_conditions: the condition of each test dataloader, in order.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        *,
        max_depth: float | None = None,
        inverse_scale: float = 1000.0,
        test_conditions: Sequence[str] = (),
        panel_dir: str | Path | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.max_depth = max_depth
        self.inverse_scale = inverse_scale
        self.test_conditions = list(test_conditions)
        self.panel_dir = Path(panel_dir) if panel_dir is not None else None
        # Stored in every checkpoint, so a checkpoint says exactly how it was trained.
        self.save_hyperparameters({"config": cfg.model_dump(mode="json")})
        net = cfg.network
        self.network: DepthNetwork = build_network(net.name, size=net.size, **net.options)
        self.projection: nn.Conv2d | None = None
        if cfg.loss.contrastive.enabled:
            # Training-only 1x1 projection of the guidance feature (docs/method.md §2.3).
            self.projection = nn.Conv2d(self.network.guidance_channels, net.proj_dim, 1)
        self._val = MetricAccumulator(max_depth=max_depth, inverse_scale=inverse_scale)
        self._test: dict[str, _PerImage] = {}
        self._panels_written: set[str] = set()
        self.test_results: dict[str, float] = {}

    # -- the loss -------------------------------------------------------------------------

    @property
    def uses_pseudo(self) -> bool:
        return needs_pseudo(self.cfg)

    def pseudo_weights(self, epoch: int) -> tuple[float, float]:
        """(weight of L_SI, weight of L_contr) inside L_pseudo at a 0-based epoch (eq. 11)."""
        loss = self.cfg.loss
        return pseudo_weights(
            epoch,
            self.cfg.trainer.max_epochs,
            si=loss.scale_invariant.enabled,
            contr=loss.contrastive.enabled,
        )

    def compute_loss(self, batch: Batch, out: NetOutput) -> dict[str, Tensor]:
        """Every term of the total loss for one batch (keys: loss, loss_base, loss_si, ...)."""
        lc = self.cfg.loss
        terms: dict[str, Tensor] = {}
        terms["loss_base"] = base_loss(
            out.depth,
            batch["gt"],
            batch["image"],
            w_edge=lc.w_edge,
            w_gt=lc.w_gt,
            aux_preds=out.aux_preds,
        )
        total = terms["loss_base"]
        if self.uses_pseudo:
            w_si, w_contr = self.pseudo_weights(self.current_epoch)
            terms["beta"] = out.depth.new_tensor(w_si)
            pseudo = batch["pseudo"]
            pseudo_loss = out.depth.new_zeros(())
            # Only the term with a non-zero weight this epoch is computed (stage-wise).
            if w_si > 0:
                si = lc.scale_invariant
                terms["loss_si"] = scale_invariant_loss(
                    out.depth, pseudo, alpha=si.alpha, lam=si.lam
                )
                pseudo_loss = pseudo_loss + w_si * terms["loss_si"]
            if w_contr > 0:
                assert self.projection is not None
                cc = lc.contrastive
                terms["loss_contr"] = contrastive_loss(
                    self.projection(out.guidance),
                    pseudo,
                    batch["gt"],
                    n=cc.n,
                    psi_min=cc.psi_min,
                    psi_max=cc.psi_max,
                    temperature=cc.temperature,
                    bin_width=cc.bin_width,
                )
                pseudo_loss = pseudo_loss + w_contr * terms["loss_contr"]
            total = total + lc.w_pseudo * pseudo_loss
        terms["loss"] = total
        return terms

    # -- Lightning hooks --------------------------------------------------------------------

    def forward(self, batch: Batch) -> NetOutput:
        return self.network(batch)

    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        terms = self.compute_loss(batch, self.network(batch))
        for name, value in terms.items():
            if not torch.isfinite(value).all():
                raise NonFiniteLossError(
                    f"train/{name} became {float(value)} at step {self.global_step} "
                    f"(epoch {self.current_epoch}); stopping instead of continuing silently"
                )
        bs = batch["image"].shape[0]
        self.log_dict({f"train/{k}": v.detach() for k, v in terms.items()}, batch_size=bs)
        return terms["loss"]

    def setup(self, stage: str) -> None:
        if self.trainer.global_rank != 0:
            self.panel_dir = None  # rank 0 writes the panels

    def on_validation_epoch_start(self) -> None:
        self._val.reset()

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        # The GT as stored where it is not on the image grid (ViViD): metrics at its resolution.
        self._val.update(self.network(batch).depth, batch.get("gt_native", batch["gt"]))

    def on_validation_epoch_end(self) -> None:
        if self._val.count == 0:
            return
        values = self._val.compute()
        self.log_dict({f"val/{k}": values[k] for k in METRIC_NAMES}, sync_dist=True)

    def on_test_epoch_start(self) -> None:
        acc = lambda: _PerImage(  # noqa: E731
            max_depth=self.max_depth,
            inverse_scale=self.inverse_scale,
            per_image=self.trainer.world_size > 1,
        )
        self._test = {c: acc() for c in self.test_conditions}
        self._test.update({f"{c}/dense": acc() for c in self.test_conditions})

    def test_step(self, batch: Batch, batch_idx: int, dataloader_idx: int = 0) -> None:
        condition = self.test_conditions[dataloader_idx]
        pred = predict_depth(self.network, batch, flip=self.cfg.network.test_flip)
        gt = batch.get("gt_native", batch["gt"])  # the GT's own resolution (docs/datasets.md §6)
        self._test[condition].update(pred, gt, keys=batch["frame"])
        if "gt_dense" in batch:
            self._test[f"{condition}/dense"].update(pred, batch["gt_dense"], keys=batch["frame"])
        if self.panel_dir is not None and condition not in self._panels_written:
            self._panels_written.add(condition)
            write_prediction_panel(
                self.panel_dir / f"{condition}.png", batch, pred, max_depth=self.max_depth
            )

    def on_test_epoch_end(self) -> None:
        results: dict[str, float] = {}
        pooled = {"all": [], "all/dense": []}  # type: dict[str, list[MetricAccumulator]]
        for key, acc in _gather_images(self._test).items():
            if acc.count == 0:
                continue
            pooled["all/dense" if key.endswith("/dense") else "all"].append(acc)
            for metric, value in acc.compute().items():
                if metric in METRIC_NAMES:
                    results[f"test/{key}/{metric}"] = float(value)
        for key, accs in pooled.items():
            if accs:
                merged = MetricAccumulator.pool(accs)
                for metric, value in merged.compute().items():
                    if metric in METRIC_NAMES:
                        results[f"test/{key}/{metric}"] = float(value)
        self.test_results = results
        if self.trainer.world_size > 1:
            # Every rank holds the same gathered values; as float64 tensors they reach the
            # main process (which reads them from the logged metrics) without rounding.
            exact = {k: torch.tensor(v, dtype=torch.float64) for k, v in results.items()}
            self.log_dict(exact, sync_dist=True)
        else:
            self.log_dict(results)

    def configure_optimizers(self) -> Any:
        oc = self.cfg.optim
        params = [p for p in self.parameters() if p.requires_grad]
        opt_cls = torch.optim.Adam if oc.name == "adam" else torch.optim.AdamW
        optimizer = opt_cls(params, lr=oc.lr, weight_decay=oc.weight_decay)
        if oc.scheduler == "none":
            return optimizer
        if oc.scheduler == "cosine_warm_restarts":
            period = oc.restart_epochs or self.cfg.trainer.max_epochs
            sched: Any = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
                optimizer, T_0=period, eta_min=oc.min_lr
            )
            return {
                "optimizer": optimizer,
                "lr_scheduler": {"scheduler": sched, "interval": "epoch"},
            }
        # One-cycle (BP-Net's recipe): cosine, div 40, final div 0.1, 10% warm-up, per step.
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=oc.lr,
            total_steps=total,
            pct_start=0.1,
            div_factor=40.0,
            final_div_factor=0.1,
            anneal_strategy="cos",
            cycle_momentum=False,
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


class _PerImage:
    """A test split's metrics. Under DDP (``per_image``) they are kept per image, keyed by
    frame (``Batch["frame"]``), so that the ranks' shards merge exactly: a frame seen twice
    (the sampler's padding) counts once. In one process, one accumulator over the batches, as
    ``cops.evaluate`` computes them (same batches, same float32 rounding)."""

    def __init__(self, *, max_depth: float | None, inverse_scale: float, per_image: bool) -> None:
        self.max_depth, self.inverse_scale = max_depth, inverse_scale
        self.images: dict[str, MetricAccumulator] = {}
        self.whole = (
            None
            if per_image
            else MetricAccumulator(max_depth=max_depth, inverse_scale=inverse_scale)
        )

    def update(self, pred: Tensor, gt: Tensor, *, keys: Sequence[str]) -> None:
        """Add a batch: ``pred``, ``gt`` (B, 1, H, W) in metres, ``keys`` its B frame ids."""
        if self.whole is not None:
            self.whole.update(pred, gt)
            return
        for i, key in enumerate(keys):
            acc = MetricAccumulator(max_depth=self.max_depth, inverse_scale=self.inverse_scale)
            acc.update(pred[i : i + 1], gt[i : i + 1])  # (1, 1, H, W)
            self.images.setdefault(key, acc)

    def pooled(self) -> MetricAccumulator:
        """One accumulator over every image (in frame order, per image)."""
        if self.whole is not None:
            return self.whole
        out = MetricAccumulator(max_depth=self.max_depth, inverse_scale=self.inverse_scale)
        for key in sorted(self.images):
            out.merge(self.images[key])
        return out


def _gather_images(splits: dict[str, _PerImage]) -> dict[str, MetricAccumulator]:
    """Each split's accumulator over the images of every rank (each frame once)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        world = torch.distributed.get_world_size()
        if world > 1:
            mine = {key: split.images for key, split in splits.items()}
            everyone: list[Any] = [None] * world
            torch.distributed.all_gather_object(everyone, mine)
            for records in everyone:
                for key, images in records.items():
                    for frame, acc in images.items():
                        splits[key].images.setdefault(frame, acc)
    return {key: split.pooled() for key, split in splits.items()}


class ChannelsLast(Callback):
    """``trainer.channels_last``: the module's 4-D weights and each batch's image and sparse
    depth in NHWC, which the convolutions of every network accept (the losses, metrics and
    targets keep their layout; shapes never change). Tensor cores read NHWC natively; on a
    CPU it is only a layout."""

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        pl_module.to(memory_format=torch.channels_last)

    def _nhwc(self, batch: Any) -> None:
        for key in ("image", "sparse"):
            if isinstance(batch.get(key), Tensor) and batch[key].dim() == 4:
                batch[key] = batch[key].contiguous(memory_format=torch.channels_last)

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, *a: Any
    ) -> None:
        self._nhwc(batch)

    def on_validation_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, *a: Any
    ) -> None:
        self._nhwc(batch)

    def on_test_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, *a: Any
    ) -> None:
        self._nhwc(batch)


class EMACallback(Callback):
    """Exponential moving average of the network's weights, used for validation and testing.

    The shadow weights are updated after every optimiser step and swapped in for the
    validation and test loops (BP-Net's recipe: decay 0.9999); they travel in checkpoints.
    """

    def __init__(self, decay: float) -> None:
        self.decay = decay
        self.shadow: dict[str, Tensor] = {}
        self._backup: dict[str, Tensor] = {}

    def _state(self, pl_module: pl.LightningModule) -> dict[str, Tensor]:
        network = pl_module.network
        assert isinstance(network, nn.Module)
        return {k: v for k, v in network.state_dict().items() if v.dtype.is_floating_point}

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, *a: Any
    ) -> None:
        state = self._state(pl_module)
        if not self.shadow:
            self.shadow = {k: v.detach().clone() for k, v in state.items()}
            return
        with torch.no_grad():
            for k, v in state.items():
                self.shadow[k].lerp_(v.detach(), 1.0 - self.decay)

    def _swap_in(self, pl_module: pl.LightningModule) -> None:
        if not self.shadow:
            return
        state = self._state(pl_module)
        self._backup = {k: v.detach().clone() for k, v in state.items()}
        with torch.no_grad():
            for k, v in state.items():
                v.copy_(self.shadow[k])

    def _swap_out(self, pl_module: pl.LightningModule) -> None:
        if not self._backup:
            return
        with torch.no_grad():
            for k, v in self._state(pl_module).items():
                v.copy_(self._backup[k])
        self._backup = {}

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._swap_in(pl_module)

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._swap_out(pl_module)

    def on_test_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._swap_in(pl_module)

    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._swap_out(pl_module)

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "shadow": self.shadow}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.decay = float(state_dict["decay"])
        self.shadow = dict(state_dict["shadow"])


_STRATEGIES = {
    "auto": "auto",
    "ddp": "ddp_spawn",
}


def _trainer_kwargs(cfg: TrainConfig, network: DepthNetwork) -> dict[str, Any]:
    tc = cfg.trainer
    strategy = _STRATEGIES[tc.strategy]
    if strategy == "ddp_spawn" and network.may_skip_parameters:
        strategy = "ddp_spawn_find_unused_parameters_true"  # e.g. DySPN's dropped blocks
    kw: dict[str, Any] = {
        "max_epochs": tc.max_epochs,
        "accelerator": tc.accelerator,
        "devices": tc.devices,
        "precision": tc.precision,
        # Spawned ranks: a sweep worker cannot be re-launched per rank as Lightning's "ddp" does.
        "strategy": strategy,
        "gradient_clip_val": tc.gradient_clip_val,
        "log_every_n_steps": tc.log_every_n_steps,
        "check_val_every_n_epoch": tc.check_val_every_n_epoch,
        "deterministic": tc.deterministic,
        "num_sanity_val_steps": 0,
        "enable_model_summary": False,
    }
    for name in ("limit_train_batches", "limit_val_batches", "limit_test_batches"):
        value = getattr(tc, name)
        if value is not None:
            kw[name] = value
    return kw


def fit(
    cfg: TrainConfig,
    *,
    callbacks: Iterable[Callback] = (),
    logger: Logger | None = None,
    ckpt_dir: str | Path | None = None,
    progress: bool = False,
) -> dict[str, float]:
    """Train ``cfg`` to the end, then test on every test split; return the final metrics.

    Args:
        cfg: the resolved config (``cops.config.resolve_config`` / ``load_config``).
        callbacks: extra Lightning callbacks (``lightning.pytorch`` namespace), e.g. pruning.
        logger: a Lightning logger (the sweeps pass an ``MLFlowLogger`` bound to their run).
        ckpt_dir: where ``best.ckpt`` (by ``val/rmse``), ``last.ckpt``, ``config.yaml`` and
            ``panels/<condition>.png`` go. Calling ``fit`` again with the same folder resumes
            from ``last.ckpt`` (loaded with ``weights_only=True``); a finished run only re-tests.
        progress: show Lightning's progress bar.

    Returns:
        ``val/<metric>`` of the last validation, ``test/<condition>/<metric>`` per test split,
        ``test/all/<metric>`` over all test images pooled, and, where the data has a dense
        ground truth, the same under ``test/<condition>/dense/<metric>``.
    """
    import yaml

    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = CopsDataModule(cfg.data, seed=cfg.seed)
    dm.prepare_data()
    dm.setup("fit")
    if needs_pseudo(cfg) and not dm.has_pseudo:
        raise ConfigError(
            f"no pseudo-depth cache for model {cfg.data.pseudo_model!r} under "
            f"{cfg.data.root}; the COPS terms need it: precompute it with "
            f"`cops-sweep pseudo-depth {cfg.data.root} --dataset {cfg.data.dataset} --model DIR`, "
            "or disable loss.contrastive and loss.scale_invariant",
            field="data.pseudo_dir",
        )

    ckpt_path = Path(ckpt_dir) if ckpt_dir is not None else None
    module = CopsModule(
        cfg,
        max_depth=dm.max_depth,
        inverse_scale=dm.inverse_scale,
        test_conditions=dm.test_conditions,
        panel_dir=ckpt_path / "panels" if ckpt_path is not None else None,
    )
    record_network(logger, module.network, cfg)
    all_callbacks: list[Callback] = list(callbacks)
    if cfg.trainer.channels_last:
        all_callbacks.append(ChannelsLast())
    if cfg.optim.ema_decay is not None:
        all_callbacks.append(EMACallback(cfg.optim.ema_decay))
    checkpoint: ModelCheckpoint | None = None
    resume: str | None = None
    if ckpt_path is not None:
        ckpt_path.mkdir(parents=True, exist_ok=True)
        (ckpt_path / "config.yaml").write_text(
            yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
        )
        checkpoint = ModelCheckpoint(
            dirpath=ckpt_path,
            filename="best",
            monitor="val/rmse",
            mode="min",
            save_top_k=1,
            save_last=True,
            enable_version_counter=False,
            auto_insert_metric_name=False,
        )
        all_callbacks.append(checkpoint)
        if (ckpt_path / "last.ckpt").exists():
            resume = str(ckpt_path / "last.ckpt")

    with _lightning_notices_kept_out():
        trainer = pl.Trainer(
            **_trainer_kwargs(cfg, module.network),
            logger=logger if logger is not None else False,
            callbacks=all_callbacks,
            enable_checkpointing=checkpoint is not None,
            enable_progress_bar=progress,
            default_root_dir=str(ckpt_path) if ckpt_path is not None else None,
        )
        with _process_tracking_uri_kept():
            trainer.fit(module, datamodule=dm, ckpt_path=resume, weights_only=True)
            results: dict[str, float] = {
                k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")
            }
            best = checkpoint.best_model_path if checkpoint is not None else ""
            test_ckpt = best if best and Path(best).exists() else None
            trainer.test(
                module, datamodule=dm, ckpt_path=test_ckpt, weights_only=True, verbose=False
            )
    # Under DDP the ranks ran in child processes: their (rank 0) metrics came back logged.
    results.update(module.test_results or _logged(trainer, "test/"))
    for key, value in results.items():
        if not math.isfinite(value):
            raise NonFiniteLossError(f"{key} is {value} after training")
    return dict(sorted(results.items()))


def record_network(logger: Logger | None, network: DepthNetwork, cfg: TrainConfig) -> None:
    """Log on an MLflow run what the config alone does not say about the network: the
    test-time options as resolved (``test_time.json``: ``flip`` and, e.g., NLSPN's default
    ``preserve_input``) and, where ``network.options.pretrained`` loaded a file, its report
    with the file's SHA-256 (``pretrained_report.json``). Other loggers get nothing."""
    if not isinstance(logger, MLFlowLogger):
        return
    with _process_tracking_uri_kept():  # the logger's first use exports its tracking URI
        run_id = logger.run_id
        if run_id is None:
            return
        client = logger.experiment
        flip = resolve_flip(network, cfg.network.test_flip)
        test_time = {"flip": flip, **network.test_time_options()}
        client.log_dict(run_id, test_time, TEST_TIME_ARTIFACT)
        if network.pretrained_report is not None:
            client.log_dict(run_id, network.pretrained_report.to_json(), REPORT_ARTIFACT)


def _logged(trainer: pl.Trainer, prefix: str) -> dict[str, float]:
    return {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith(prefix)}


class _DropAdvert(logging.Filter):
    """Lightning's "Tip: ... try installing litlogger" line, printed by every Trainer."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage()


_ADVERT = _DropAdvert()
_LIGHTNING_PACKAGES = ("lightning.pytorch", "pytorch_lightning")


@contextlib.contextmanager
def _lightning_notices_kept_out() -> Iterator[None]:
    """Two Lightning notices that every sweep trial would print and that say nothing here:
    an advert, and "Checkpoint directory ... exists and is not empty", which holds by design
    (``config.yaml`` is written there first; a retry resumes from its ``last.ckpt``)."""
    # Lightning logs through one logger named after whichever of its two packages
    # (``lightning.pytorch``, ``pytorch_lightning``) was imported last: filter both.
    loggers = [logging.getLogger(f"{p}.utilities.rank_zero") for p in _LIGHTNING_PACKAGES]
    for logger in loggers:
        logger.addFilter(_ADVERT)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not")
            yield
    finally:
        for logger in loggers:
            logger.removeFilter(_ADVERT)


@contextlib.contextmanager
def _process_tracking_uri_kept() -> Iterator[None]:
    """Undo what Lightning's ``MLFlowLogger`` does to the process: it calls
    ``mlflow.set_tracking_uri``, which also exports ``MLFLOW_TRACKING_URI``, so one run's store
    would become the default of every later command in the process and of its children."""
    before = os.environ.get("MLFLOW_TRACKING_URI")
    try:
        yield
    finally:
        if os.environ.get("MLFLOW_TRACKING_URI") != before:
            import mlflow

            mlflow.set_tracking_uri(before)  # type: ignore[arg-type]  # None unsets it
