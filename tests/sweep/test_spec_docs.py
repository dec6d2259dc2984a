"""docs/specs.md, the spec reference: every YAML example in it is a complete spec that
validates (every profile resolved, every network option checked), and ``cops-sweep new``'s
starter validates too."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from cops.sweep import Sweep
from cops.sweep.cells import check_network_options
from cops.sweep.spec import parse_spec_text
from cops.tables import build_table
from tests.helpers.cli import cli_output
from tests.helpers.specs import ROOT

DOC = ROOT / "docs" / "specs.md"
EXAMPLES = re.findall(r"```yaml\n(.*?)```", DOC.read_text(), re.S)


def test_the_reference_has_its_examples() -> None:
    assert len(EXAMPLES) >= 8
    documented = "\n".join(EXAMPLES)
    for key in ("base:", "when:", "grid:", "seeds:", "objective:", "mode: search", "profiles:"):
        assert key in documented, key
    for key in ("columns:", "conditions:", "groups:", "metrics:", "plots:", "baseline:"):
        assert key in documented, key


@pytest.mark.parametrize("text", EXAMPLES, ids=lambda t: t.split("\n", 1)[0])
def test_every_example_validates(text: str) -> None:
    spec = parse_spec_text(text, source="docs/specs.md")
    for profile in spec.profiles:
        sweep = Sweep(spec, text=text, profile=profile)
        check_network_options(sweep.configs(), source=f"docs/specs.md {spec.name}")
        if spec.table is not None:  # the layout fits the cells: each in one row and group
            table = build_table(spec.table, sweep.cells(), None, seeds=sweep.seeds)
            assert table.to_markdown()


def test_new_writes_a_starter_that_validates(
    workdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli_output(["new", "my_ablation"], capsys)
    path = workdir / "sweeps" / "my_ablation.yaml"
    assert code == 0 and "wrote sweeps/my_ablation.yaml" in out, err
    text = path.read_text()
    assert text.count("#") >= 10  # commented: it explains itself
    code, out, err = cli_output(["validate", "my_ablation"], capsys)
    assert code == 0, err
    code, _, err = cli_output(["new", "my_ablation"], capsys)  # never overwritten
    assert code == 2 and "exists" in err, err
    assert path.read_text() == text
