"""The example package tests/plugins/cops_tinyunet (docs/networks.md §13), installed the way
pip leaves it: its sources in a site folder, beside a ``.dist-info`` holding the entry points
its pyproject declares. Put the folder on ``PYTHONPATH`` and ``network.name: tinyunet`` is a
network; remove it and the package is gone."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

from tests.helpers.specs import ROOT

PLUGIN = ROOT / "tests" / "plugins" / "cops_tinyunet"


def install_plugin(site: Path) -> Path:
    """The package as pip leaves it in ``site``; returns ``site``."""
    project = tomllib.loads((PLUGIN / "pyproject.toml").read_text())["project"]
    dist = site / f"cops_tinyunet-{project['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n"
    )
    lines = []
    for group, points in project["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {target}" for name, target in points.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    shutil.copytree(PLUGIN / "src" / "cops_tinyunet", site / "cops_tinyunet")
    return site
