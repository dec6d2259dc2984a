"""ImageNet ResNet files -> our encoders: strict, bit-exact mapping and its report.

No weights can be downloaded, so the files are written here with torchvision's exact key
names and shapes, from the documented architectures (He et al. 2016, Table 1; torchvision's
``resnet.py``): a 7x7/2 stem ``conv1`` + ``bn1``, four stages ``layer1``-``layer4`` of widths
64, 128, 256, 512 (stride 2 from ``layer2`` on), BasicBlocks (3x3, 3x3) for ResNet-18/34 and
Bottlenecks (1x1, 3x3, 1x1 with expansion 4) for ResNet-50, a 1x1 ``downsample`` conv + BN on
the first block of a stage whose shape changes, and a 1000-way ``fc``. timm's ``resnet*``
models keep these names; its file here is a ``.safetensors`` without BatchNorm counters.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from cops.errors import ConfigError
from cops.networks import build_network
from cops.networks.pretrained import REPORT_ARTIFACT, load_resnet_stages, resnet_arch

BLOCKS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3), "resnet50": (3, 4, 6, 3)}
WIDTHS = (64, 128, 256, 512)


def _bn(prefix: str, c: int, *, counters: bool) -> dict[str, tuple[int, ...]]:
    out = {f"{prefix}.{k}": (c,) for k in ("weight", "bias", "running_mean", "running_var")}
    if counters:
        out[f"{prefix}.num_batches_tracked"] = ()
    return out


def resnet_shapes(arch: str, *, counters: bool = True) -> dict[str, tuple[int, ...]]:
    """torchvision's ResNet state-dict keys and shapes, in its order."""
    bottleneck = arch == "resnet50"
    exp = 4 if bottleneck else 1
    shapes: dict[str, tuple[int, ...]] = {"conv1.weight": (64, 3, 7, 7)}
    shapes |= _bn("bn1", 64, counters=counters)
    cin = 64
    for i, (n, w) in enumerate(zip(BLOCKS[arch], WIDTHS, strict=True), start=1):
        for j in range(n):
            p = f"layer{i}.{j}"
            stride = 2 if (i > 1 and j == 0) else 1
            if bottleneck:
                shapes[f"{p}.conv1.weight"] = (w, cin, 1, 1)
                shapes |= _bn(f"{p}.bn1", w, counters=counters)
                shapes[f"{p}.conv2.weight"] = (w, w, 3, 3)
                shapes |= _bn(f"{p}.bn2", w, counters=counters)
                shapes[f"{p}.conv3.weight"] = (w * exp, w, 1, 1)
                shapes |= _bn(f"{p}.bn3", w * exp, counters=counters)
            else:
                shapes[f"{p}.conv1.weight"] = (w, cin, 3, 3)
                shapes |= _bn(f"{p}.bn1", w, counters=counters)
                shapes[f"{p}.conv2.weight"] = (w, w, 3, 3)
                shapes |= _bn(f"{p}.bn2", w, counters=counters)
            if j == 0 and (stride != 1 or cin != w * exp):
                shapes[f"{p}.downsample.0.weight"] = (w * exp, cin, 1, 1)
                shapes |= _bn(f"{p}.downsample.1", w * exp, counters=counters)
            cin = w * exp
    shapes["fc.weight"] = (1000, 512 * exp)
    shapes["fc.bias"] = (1000,)
    return shapes


def resnet_state(arch: str, *, seed: int = 0, counters: bool = True) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    state = {}
    for k, shape in resnet_shapes(arch, counters=counters).items():
        if k.endswith("num_batches_tracked"):
            state[k] = torch.tensor(12345, dtype=torch.long)
        else:
            state[k] = torch.randn(shape, generator=g)
    return state


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_written_files_have_the_documented_sizes() -> None:
    # Parameter counts of torchvision's models (its docs): 11.69M, 21.80M, 25.56M.
    for arch, count in (
        ("resnet18", 11_689_512),
        ("resnet34", 21_797_672),
        ("resnet50", 25_557_032),
    ):
        shapes = resnet_shapes(arch)
        n = sum(
            torch.Size(s).numel()
            for k, s in shapes.items()
            if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))
        )
        assert n == count, arch
        assert resnet_arch(dict.fromkeys(shapes, torch.zeros(()))) == arch


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("nlspn", {"backbone": "resnet18"}),
        ("s2d", {"backbone": "resnet18"}),
        ("cspn", {"backbone": "resnet18"}),
        ("dyspn", {"backbone": "resnet18"}),
    ],
)
def test_torchvision_layers_arrive_bit_exact_and_the_rest_is_listed(
    tmp_path: Path, name: str, options: dict[str, str]
) -> None:
    state = resnet_state("resnet18")
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    torch.manual_seed(0)
    scratch = build_network(name, **options)
    torch.manual_seed(0)
    net = build_network(name, pretrained=str(path), **options)
    report = net.pretrained_report
    assert report is not None and report.arch == "resnet18" and report.sha256 == _sha(path)
    own = net.state_dict()
    stage_keys = [k for k in state if k.startswith("layer")]
    se = [k for k in own if k.startswith("backbone.layer") and ".se." in k]
    assert (name == "dyspn") == bool(se)  # DySPN's squeeze-excitation has no ImageNet weights
    # Every stage tensor of the file arrives, bit-exact, at backbone.<same key>.
    assert sorted(report.loaded.values()) == sorted(stage_keys)
    for key in stage_keys:
        assert report.loaded[f"backbone.{key}"] == key
        assert torch.equal(own[f"backbone.{key}"], state[key]), key
    # The stem and the classifier are not copied (NLSPN keeps its own RGB and depth stems).
    assert set(report.skipped) == {k for k in state if not k.startswith("layer")}
    assert "conv1.weight" in report.skipped and "fc.weight" in report.skipped
    # Everything else keeps the initialisation it has without the file.
    assert set(report.missing) == set(own) - set(report.loaded)
    assert set(se) <= set(report.missing)
    for key in report.missing:
        assert torch.equal(own[key], scratch.state_dict()[key]), key
    assert json.loads(json.dumps(report.to_json()))["counts"]["loaded"] == len(stage_keys)


def test_completionformer_takes_resnet34_layer1_and_layer2_as_its_embedding(
    tmp_path: Path,
) -> None:
    state = resnet_state("resnet34", seed=1)
    path = tmp_path / "resnet34.pth"
    torch.save(state, path)
    net = build_network("completionformer", pretrained=str(path))
    report = net.pretrained_report
    assert report is not None and report.arch == "resnet34"
    own = net.state_dict()
    for i in (1, 2):
        keys = [k for k in state if k.startswith(f"layer{i}.")]
        for key in keys:
            dst = f"backbone.former.embed_layer{key[len('layer') :]}"
            assert report.loaded[dst] == key and torch.equal(own[dst], state[key]), key
    skipped = {k for k in state if not k.startswith(("layer1.", "layer2."))}
    assert set(report.skipped) == skipped  # stem, layer3, layer4, fc
    assert any(k.startswith("layer4.") for k in report.skipped)


def test_timm_safetensors_without_bn_counters(tmp_path: Path) -> None:
    state = resnet_state("resnet18", seed=2, counters=False)
    path = tmp_path / "resnet18.a1_in1k.safetensors"
    save_file(state, str(path))
    net = build_network("nlspn", backbone="resnet18", pretrained=str(path))
    report = net.pretrained_report
    assert report is not None and report.sha256 == _sha(path)
    own = net.state_dict()
    for key in (k for k in state if k.startswith("layer")):
        assert torch.equal(own[f"backbone.{key}"], state[key]), key
    counters = [k for k in own if k.startswith("backbone.layer") and "num_batches" in k]
    assert counters and set(counters) <= set(report.missing)


def test_nested_and_ddp_wrapped_files_unwrap(tmp_path: Path) -> None:
    state = resnet_state("resnet18", seed=3)
    path = tmp_path / "wrapped.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in state.items()}}, path)
    net = build_network("s2d", backbone="resnet18", pretrained=str(path))
    assert torch.equal(
        net.state_dict()["backbone.layer4.1.conv2.weight"], state["layer4.1.conv2.weight"]
    )


def _one_line(err: pytest.ExceptionInfo[ConfigError]) -> str:
    message = str(err.value)
    assert "\n" not in message and message.startswith("network.options.pretrained: ")
    return message


def test_mismatching_files_fail_with_the_first_key_and_its_shapes(tmp_path: Path) -> None:
    torch.save(resnet_state("resnet50"), tmp_path / "r50.pth")
    with pytest.raises(ConfigError) as err:
        build_network("nlspn", pretrained=str(tmp_path / "r50.pth"))
    message = _one_line(err)
    assert "(resnet50)" in message
    assert "layer1.0.conv1.weight is (64, 64, 1, 1) in the file, (64, 64, 3, 3) in the network" in (
        message
    )

    torch.save(resnet_state("resnet18"), tmp_path / "r18.pth")
    with pytest.raises(ConfigError) as err:
        build_network("nlspn", pretrained=str(tmp_path / "r18.pth"))  # paper = ResNet-34
    assert "layer1.2.conv1.weight is missing" in _one_line(err)

    with pytest.raises(ConfigError) as err:  # tiny widths have no ImageNet counterpart
        build_network("nlspn", size="tiny", pretrained=str(tmp_path / "r18.pth"))
    assert "layer1.0.conv1.weight is (64, 64, 3, 3) in the file, (16, 16, 3, 3)" in _one_line(err)

    extra = resnet_state("resnet18")
    extra["layer2.0.se.fc.weight"] = torch.zeros(8, 128)
    torch.save(extra, tmp_path / "extra.pth")
    net = build_network("nlspn", backbone="resnet18")
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(ConfigError) as err:
        load_resnet_stages(
            net, tmp_path / "extra.pth", stages={"layer2": "backbone.layer2"}, network="nlspn"
        )
    assert "layer2.0.se.fc.weight (8, 128) has no counterpart" in _one_line(err)
    after = net.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # nothing half-loaded


def test_unreadable_files_and_networks_without_an_imagenet_encoder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"pretrained file .*nope\.pth does not exist"):
        build_network("dyspn", pretrained=str(tmp_path / "nope.pth"))
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="cannot read pretrained file"):
        build_network("cspn", pretrained=str(tmp_path / "junk.pth"))
    torch.save({"epoch": 3}, tmp_path / "odd.pth")
    with pytest.raises(ConfigError, match="'epoch' is not a tensor"):
        build_network("s2d", pretrained=str(tmp_path / "odd.pth"))
    # GuideNet, LRRU and BP-Net train from scratch officially and their encoders are not an
    # ImageNet ResNet's (docs/networks.md §1.7): the option is refused by name.
    for name in ("guidenet", "lrru", "bpnet"):
        with pytest.raises(ConfigError, match="has no option 'pretrained'"):
            build_network(name, size="tiny", pretrained=str(tmp_path / "junk.pth"))


def test_the_report_is_logged_on_the_mlflow_run(tmp_path: Path) -> None:
    from lightning.pytorch.loggers import MLFlowLogger
    from mlflow.tracking import MlflowClient

    from cops.config import resolve_config
    from cops.networks.testtime import TEST_TIME_ARTIFACT
    from cops.train import record_network

    torch.save(resnet_state("resnet18"), tmp_path / "r18.pth")
    net = build_network("nlspn", backbone="resnet18", pretrained=str(tmp_path / "r18.pth"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    logger = MLFlowLogger(
        experiment_name="pretrained", tracking_uri=uri, artifact_location=str(tmp_path / "art")
    )
    cfg = resolve_config("synthetic", overrides=["network.test_flip=true"])
    before = os.environ.get("MLFLOW_TRACKING_URI")
    record_network(logger, net, cfg)
    assert os.environ.get("MLFLOW_TRACKING_URI") == before  # the process's default is kept
    client = MlflowClient(tracking_uri=uri)
    run_id = logger.run_id
    assert run_id is not None
    got = json.loads(
        Path(client.download_artifacts(run_id, REPORT_ARTIFACT, str(tmp_path))).read_text()
    )
    assert got["sha256"] == _sha(tmp_path / "r18.pth") and got["arch"] == "resnet18"
    assert got["skipped"] == list(net.pretrained_report.skipped)  # type: ignore[union-attr]
    test_time = json.loads(
        Path(client.download_artifacts(run_id, TEST_TIME_ARTIFACT, str(tmp_path))).read_text()
    )
    assert test_time == {"flip": True, "preserve_input": "test"}


def test_the_paper_preset_names_the_file_and_refuses_to_train_without_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cops.config import resolve_config
    from cops.sweep.preflight import preflight

    def options(*overrides: str) -> dict[str, object]:
        return dict(resolve_config("paper", overrides=list(overrides)).network.options)

    assert options() == {"pretrained": "${COPS_PRETRAINED_DIR}/resnet34.pth"}
    assert options("network.options.backbone=resnet18")["pretrained"] == (
        "${COPS_PRETRAINED_DIR}/resnet18.pth"
    )
    for name in ("dyspn", "completionformer", "cspn"):
        assert options(f"network.name={name}") == {
            "pretrained": "${COPS_PRETRAINED_DIR}/resnet34.pth"
        }
    for name in ("s2d", "guidenet", "lrru", "bpnet"):  # from scratch officially
        assert options(f"network.name={name}") == {}
    assert options("network.size=tiny") == {}  # no ImageNet ResNet has tiny widths
    assert options("network.options.pretrained=null") == {"pretrained": None}
    assert options("network.options.pretrained=/w/r34.pth") == {"pretrained": "/w/r34.pth"}
    assert resolve_config("synthetic").network.options == {}

    folder = tmp_path / "imagenet"
    folder.mkdir()
    monkeypatch.setenv("COPS_PRETRAINED_DIR", str(folder))
    cfg = resolve_config("paper", overrides=["network.options.backbone=resnet18"])
    lines = [str(p) for p in preflight([cfg]).problems if "pretrained" in p.where]
    assert lines == [
        "network.options.pretrained: ${COPS_PRETRAINED_DIR}/resnet18.pth "
        f"({folder / 'resnet18.pth'}) does not exist; fix: put torchvision's or timm's "
        "resnet18.pth there (set COPS_PRETRAINED_DIR to its folder), or --set "
        "network.options.pretrained=PATH, or network.options.pretrained=null to train from "
        "scratch"
    ]
    with pytest.raises(ConfigError, match=r"resnet18\.pth does not exist"):
        build_network("nlspn", **cfg.network.options)  # never silently from scratch

    state = resnet_state("resnet18", seed=4)
    torch.save(state, folder / "resnet18.pth")
    assert not [p for p in preflight([cfg]).problems if "pretrained" in p.where]
    net = build_network("nlspn", **cfg.network.options)
    assert net.pretrained_report is not None
    assert net.pretrained_report.path == str(folder / "resnet18.pth")
    assert torch.equal(
        net.state_dict()["backbone.layer3.0.conv1.weight"], state["layer3.0.conv1.weight"]
    )


def test_a_checkpoint_loads_without_the_imagenet_file(tmp_path: Path) -> None:
    from cops.config import resolve_config
    from cops.inference import load_checkpoint

    weights = tmp_path / "r18.pth"
    torch.save(resnet_state("resnet18", seed=5), weights)
    cfg = resolve_config(
        "synthetic",
        overrides=[
            "network.name=s2d",
            "network.size=paper",
            "network.options.backbone=resnet18",
            f"network.options.pretrained={weights}",
        ],
    )
    trained = build_network("s2d", **cfg.network.options)
    blob = {
        "hyper_parameters": {"config": cfg.model_dump(mode="json")},
        "state_dict": {f"network.{k}": v for k, v in trained.state_dict().items()},
    }
    torch.save(blob, tmp_path / "best.ckpt")
    weights.unlink()  # evaluation elsewhere: the checkpoint holds every weight
    network, _ = load_checkpoint(tmp_path / "best.ckpt")
    assert network.pretrained_report is None
    for key, value in trained.state_dict().items():
        assert torch.equal(network.state_dict()[key], value), key
