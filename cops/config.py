"""Typed, validated training configuration.

A ``TrainConfig`` is built from a preset (``PRESETS``), an optional YAML file that names the
preset and lists only its differences, and dotted overrides such as ``loss.contrastive.n=60``.
The same dotted overrides are a sweep trial's parameters, so any trial is reproducible from the
command line::

    cops-sweep train my.yaml loss.contrastive.n=60 network.size=tiny

Every model is frozen and rejects unknown keys; validation errors name the dotted field
(``ConfigError``).
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from cops import plugins, schema
from cops._util import Frozen, json_hash, validation_error
from cops.errors import ConfigError

__all__ = [
    "PRESETS",
    "ContrastiveConfig",
    "DataConfig",
    "LossConfig",
    "NetworkConfig",
    "OptimConfig",
    "ScaleInvariantConfig",
    "SynthSpec",
    "TrainConfig",
    "TrainerConfig",
    "apply_overrides",
    "config_hash",
    "flatten",
    "load_config",
    "needs_pseudo",
    "parse_override",
    "resolve_config",
]


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------


class SynthSpec(Frozen):
    """A synthetic dataset that the data layer writes into ``DataConfig.root`` on first use."""

    preset: Literal["ms2", "vivid"] = "ms2"
    frames: int = Field(300, ge=10, description="total frames over all splits (>= 2 per split)")
    size: tuple[int, int] = Field((64, 160), description="thermal (H, W) in pixels")
    seed: int = 0


class DataConfig(Frozen):
    dataset: Literal["ms2", "vivid"] = "ms2"
    root: Path = Path("data/MS2")
    modality: Literal["thermal", "rgb"] = "thermal"
    crop: tuple[int, int] | None = Field(
        (256, 640), description="training crop (H, W); None = full"
    )
    augment: bool = True
    sample_step: int | None = Field(
        None, ge=1, description="None = the official per-split stride (train 1, val 3, test 10)"
    )
    test_splits: tuple[str, ...] | None = Field(
        None, description="None = every test split of the dataset"
    )
    max_depth: float | None = Field(
        None,
        gt=0,
        description="evaluation range in metres; None = the dataset's (MS2 80, ViViD 10)",
    )
    pseudo_dir: Path | None = Field(
        None, description="pseudo-depth cache; None = <root>/pseudo_depth/<pseudo_model>"
    )
    pseudo_model: str = "depth-anything-v2-metric-outdoor-large"
    thermal_clip: Literal["image", "group"] = "image"
    thermal_rearrange: bool = False
    rgb_norm: Literal["official", "imagenet"] = Field(
        "official", description="RGB mean/std: official 0.45/0.225 (SupDepth4Thermal) or ImageNet"
    )
    eval_resolution: Literal["gt", "image"] = Field(
        "gt",
        description="metrics at the GT's stored resolution (the prediction upsampled, as the "
        "official evaluations) or on the image grid (the GT resampled)",
    )
    batch_size: int = Field(12, ge=1)
    eval_batch_size: int = Field(1, ge=1)
    num_workers: int = Field(4, ge=0)
    synthesize: SynthSpec | None = None


# ---------------------------------------------------------------------------------------------
# network
# ---------------------------------------------------------------------------------------------


class NetworkConfig(Frozen):
    name: str = "nlspn"
    size: Literal["paper", "small", "tiny"] = "paper"
    options: dict[str, Any] = Field(
        default_factory=dict, description="keyword options of the network's builder"
    )
    proj_dim: int = Field(64, ge=1, description="output channels of COPS's projection head")
    test_flip: bool | None = Field(
        None,
        description="test-time flip augmentation: average the prediction with the "
        "mirrored-back prediction of the mirrored input (cops.networks.testtime); null = as "
        "the network's official test code (on for GuideNet, off for the others)",
    )

    @field_validator("name")
    @classmethod
    def _known_network(cls, name: str) -> str:
        # A built-in, an installed entry point's or a registered one (cops.plugins); only
        # names are read here, no plugin is imported.
        if name not in schema.NETWORK_NAMES and name not in plugins.network_names():
            raise ValueError(plugins.unknown_network(name))
        return name


# ---------------------------------------------------------------------------------------------
# loss
# ---------------------------------------------------------------------------------------------


class ContrastiveConfig(Frozen):
    """Depth-aware contrastive loss (docs/method.md §5)."""

    enabled: bool = True
    n: int | None = Field(60, ge=1, description="samples per pseudo-class; None = no cap")
    psi_min: int = Field(1, ge=1)
    psi_max: int | None = Field(20, ge=1, description="upper class margin; None = no bound")
    temperature: float = Field(0.1, gt=0)
    bin_width: float = Field(0.5, gt=0, description="pseudo-class width in metres")

    @model_validator(mode="after")
    def _margins(self) -> ContrastiveConfig:
        if self.psi_max is not None and self.psi_max < self.psi_min:
            raise ValueError(
                f"psi_max ({self.psi_max}) must be >= psi_min ({self.psi_min}), or null"
            )
        return self


class ScaleInvariantConfig(Frozen):
    """Scale-invariant loss on sampled pseudo-depth pixels (docs/method.md §6)."""

    enabled: bool = True
    alpha: float | None = Field(
        0.25, gt=0, le=1, description="sampled fraction of pseudo pixels; None = all"
    )
    lam: float = Field(0.5, ge=0, le=1)


class LossConfig(Frozen):
    w_edge: float = Field(0.01, ge=0)
    w_gt: float = Field(1.0, ge=0)
    w_pseudo: float = Field(0.2, ge=0)
    contrastive: ContrastiveConfig = ContrastiveConfig()
    scale_invariant: ScaleInvariantConfig = ScaleInvariantConfig()


# ---------------------------------------------------------------------------------------------
# optimisation and trainer
# ---------------------------------------------------------------------------------------------


class OptimConfig(Frozen):
    name: Literal["adam", "adamw"] = "adam"
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(0.0, ge=0)
    scheduler: Literal["cosine_warm_restarts", "onecycle", "none"] = "cosine_warm_restarts"
    # Resolved (docs/method.md §8.2): the paper names cosine annealing with warm restarts but
    # no period; we restart every `restart_epochs` epochs (None = one cycle over the whole run).
    restart_epochs: int | None = Field(10, ge=1)
    min_lr: float = Field(1e-6, ge=0)
    ema_decay: float | None = Field(None, gt=0, lt=1, description="EMA of weights (BP-Net recipe)")


class TrainerConfig(Frozen):
    """Options passed through to ``lightning.Trainer``."""

    max_epochs: int = Field(40, ge=1)
    accelerator: str = "auto"
    devices: int | str = "auto"
    # "ddp": one process per device, started by cops (forked, so it works inside a sweep
    # worker as well as from `cops-sweep train`); "auto" is Lightning's choice on one device.
    strategy: Literal["auto", "ddp"] = "auto"
    # Mixed precision ("bf16-mixed", "16-mixed"): the losses and metrics compute their
    # delicate parts in float32 (cops.losses, cops.metrics).
    precision: Literal["32-true", "32", "bf16-mixed", "16-mixed"] = "32-true"
    # NHWC memory format for the network and its image inputs, on CUDA only (a no-op on CPU).
    channels_last: bool = False
    gradient_clip_val: float | None = Field(None, gt=0)
    limit_train_batches: int | float | None = None
    limit_val_batches: int | float | None = None
    limit_test_batches: int | float | None = None
    log_every_n_steps: int = Field(50, ge=1)
    check_val_every_n_epoch: int = Field(1, ge=1)
    deterministic: bool = False


class TrainConfig(Frozen):
    seed: int = 0
    data: DataConfig = DataConfig()
    network: NetworkConfig = NetworkConfig()
    loss: LossConfig = LossConfig()
    optim: OptimConfig = OptimConfig()
    trainer: TrainerConfig = TrainerConfig()


def needs_pseudo(cfg: TrainConfig) -> bool:
    """Whether the config's loss uses pseudo-depth (either COPS term, with a positive weight)."""
    loss = cfg.loss
    return (loss.contrastive.enabled or loss.scale_invariant.enabled) and loss.w_pseudo > 0


# ---------------------------------------------------------------------------------------------
# presets
# ---------------------------------------------------------------------------------------------

#: The networks whose official code starts from ImageNet weights, and the ResNet their encoder
#: takes at paper size (CSPN's official ResNet-50 is our ResNet-34 backbone; docs/networks.md).
PAPER_PRETRAINED: dict[str, str] = {
    "nlspn": "resnet34",
    "dyspn": "resnet34",
    "completionformer": "resnet34",
    "cspn": "resnet34",
}

#: Where the paper preset looks for the ImageNet files, expanded when the network is built.
PRETRAINED_DIR_VAR = "COPS_PRETRAINED_DIR"


def _paper_pretrained(tree: dict[str, Any]) -> dict[str, Any]:
    """The paper preset trains as the authors do: a network of ``PAPER_PRETRAINED`` at paper
    size gets ``network.options.pretrained: ${COPS_PRETRAINED_DIR}/<resnet>.pth`` (the
    ``backbone`` option's ResNet when given) unless the options name one; ``null`` there trains
    from scratch. The variable stays unexpanded in the config, so a trial's identity does not
    depend on the machine; the preflight and the builder expand it, and refuse a missing file."""
    network = tree.get("network")
    network = network if isinstance(network, dict) else {}
    name = network.get("name", NetworkConfig.model_fields["name"].default)
    size = network.get("size", NetworkConfig.model_fields["size"].default)
    options = network.get("options")
    options = options if isinstance(options, dict) else {}
    if name not in PAPER_PRETRAINED or size != "paper" or "pretrained" in options:
        return tree
    arch = options.get("backbone") or PAPER_PRETRAINED[name]
    path = f"${{{PRETRAINED_DIR_VAR}}}/{arch}.pth"
    return apply_overrides(tree, {"network.options.pretrained": path})


#: Named starting points. A config file names one (``preset: synthetic``) and lists only the
#: differences. Values are nested dicts of TrainConfig fields. ``paper`` also names the
#: ImageNet file of the networks that start from one (``_paper_pretrained``).
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's setting (docs/method.md §8): MS2 thermal, NLSPN ResNet-34, batch 12,
    # 40 epochs, 640x256 training crops, the full COPS loss.
    "paper": {},
    # The embedded default: the synthetic MS2 set written on first use, tiny networks, small
    # images and a few epochs, so a sweep runs in minutes on a laptop CPU.
    "synthetic": {
        "data": {
            "root": "cops-runs/data/synthetic-ms2",
            "crop": None,
            "sample_step": 1,
            "batch_size": 4,
            "eval_batch_size": 4,
            "num_workers": 0,
            "pseudo_model": "synthetic",
            "synthesize": {"preset": "ms2", "frames": 300, "size": [64, 160], "seed": 0},
        },
        "network": {"size": "tiny"},
        "trainer": {"max_epochs": 4, "log_every_n_steps": 10},
        "optim": {"restart_epochs": None},
    },
}


# ---------------------------------------------------------------------------------------------
# building a config
# ---------------------------------------------------------------------------------------------


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``a.b.c=value`` into the dotted key and the YAML-parsed value."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r}: expected dotted.key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"value {raw!r} is not valid YAML ({exc})", field=key) from None
    return key, value


def apply_overrides(tree: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Return a deep copy of ``tree`` with each dotted key set to its value.

    Intermediate mappings are created as needed; unknown keys are kept so that validation can
    name them.
    """
    out = copy.deepcopy(dict(tree))
    for dotted, value in overrides.items():
        node = out
        parts = dotted.split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                prefix = ".".join(parts[: i + 1])
                raise ConfigError(f"{prefix} is a value, not a section", field=dotted)
            node = child
        node[parts[-1]] = copy.deepcopy(value)
    return out


def _deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(dict(base))
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_config(
    preset: str = "paper",
    *,
    tree: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | Iterable[str] = (),
    source: str = "config",
) -> TrainConfig:
    """Preset, then ``tree`` (nested differences), then dotted ``overrides``, validated."""
    if preset not in PRESETS:
        raise ConfigError(
            f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}",
            source=source,
            field="preset",
        )
    merged = _deep_merge(PRESETS[preset], tree or {})
    if not isinstance(overrides, Mapping):
        overrides = dict(parse_override(o) for o in overrides)
    merged = apply_overrides(merged, overrides)
    if preset == "paper":
        merged = _paper_pretrained(merged)
    try:
        return TrainConfig.model_validate(merged)
    except ValidationError as exc:
        raise validation_error(exc, ConfigError, source=source) from None


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> TrainConfig:
    """Load a YAML config (``preset:`` plus differences) and apply CLI overrides."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc.strerror})", source=str(path)) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML ({exc})", source=str(path)) from None
    if not isinstance(raw, dict):
        raise ConfigError("expected a mapping at the top level", source=str(path))
    preset = raw.pop("preset", "paper")
    return resolve_config(preset, tree=raw, overrides=overrides, source=str(path))


def flatten(cfg: BaseModel | Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten a config into ``{dotted.key: value}`` with JSON-friendly leaves."""
    tree = cfg.model_dump(mode="json") if isinstance(cfg, BaseModel) else dict(cfg)
    out: dict[str, Any] = {}
    for key, value in tree.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, prefix=f"{dotted}."))
        else:
            out[dotted] = value
    return out


def config_hash(cfg: TrainConfig, *, length: int = 12) -> str:
    """A stable hash of the fully resolved config: a trial's identity."""
    return json_hash(cfg.model_dump(mode="json"), length=length)
