"""Start-up cost of each command: the import of what it loads before its first piece of work,
and whole commands refused before any work, beside ``cops-sweep --help``.

A command pays its imports in every process: each ``cops-sweep`` call, each worker, each DDP
rank. Per module, a fresh interpreter imports it and reports the import's wall and CPU
seconds (``time.perf_counter`` / ``time.process_time`` around the import, so the
interpreter's own start is left out). The modules are taken in turn, round after round, so
that load from other jobs hits them alike; the median of ``--repeats`` rounds. Training
(``cops.train``) needs Lightning, whose import also loads torchmetrics (and with it
transformers and scipy.signal); using a trained model (eval, predict, export) does not, and
``tests/test_layers.py`` holds that.

Whole commands (``REFUSALS``): ``cops-sweep --help`` and commands that must be refused before
any work (the paper profile without its data, an option the network does not take), each run
as the user runs it, the console script in a scratch folder that is its working directory and
``HOME`` (no data, no stores, no ``COPS_*``/``MLFLOW_*`` settings); wall seconds from start to
exit. Each round runs every command once, in turn, and each refusal's ratio to that round's
``--help`` is taken in the round; the table gives the medians. ``--baseline DIR`` also runs
every command with ``cops`` imported from DIR (an earlier commit's ``git archive HEAD cops
sweeps``), in the same rounds.

Run: ``.venv/bin/python -m benchmarks.bench_startup [--repeats 5] [--baseline DIR] [--only
imports|commands]``. It prints Markdown tables for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks._machine import describe

#: (what a user runs, the module it imports first)
COMMANDS: tuple[tuple[str, str], ...] = (
    ("`cops-sweep --help`", "cops.cli"),
    ("`cops-sweep eval`", "cops.evaluate"),
    ("`cops-sweep predict`", "cops.predict"),
    ("`cops-sweep export`", "cops.export"),
    ("loading a checkpoint (`cops.load_model`'s network)", "cops.inference"),
    ("`cops-sweep train`, a worker's first fit (`cops.train`)", "cops.train"),
    ("of which `import lightning` (torch included)", "lightning"),
)

_CHILD = """
import json, time
t, c = time.perf_counter(), time.process_time()
import {module}
print(json.dumps([time.perf_counter() - t, time.process_time() - c]))
"""


def _once(module: str) -> tuple[float, float]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD.format(module=module)],
        capture_output=True,
        text=True,
        check=True,
    )
    wall, cpu = json.loads(out.stdout.strip().splitlines()[-1])
    return float(wall), float(cpu)


def _imports(repeats: int) -> None:
    times: dict[str, list[tuple[float, float]]] = {m: [] for _, m in COMMANDS}
    for _ in range(repeats):
        for _, module in COMMANDS:
            times[module].append(_once(module))
    print("\n| command | module | wall s | CPU s |")
    print("| --- | --- | ---: | ---: |")
    for label, module in COMMANDS:
        wall = statistics.median(w for w, _ in times[module])
        cpu = statistics.median(c for _, c in times[module])
        print(f"| {label} | `{module}` | {wall:.2f} | {cpu:.2f} |")


#: (what it is, its arguments, the exit code it must end with)
REFUSALS: tuple[tuple[str, tuple[str, ...], int], ...] = (
    ("`cops-sweep --help`", ("--help",), 0),
    (
        "`cops-sweep run ablation_contr.yaml`: the paper profile, no data",
        ("run", "ablation_contr.yaml"),
        2,
    ),
    (
        "`cops-sweep run ablation_contr --set network.options.depth=3`: no such option",
        ("run", "ablation_contr", "--set", "network.options.depth=3"),
        2,
    ),
)

_CLI = Path(sys.executable).parent / "cops-sweep"


def _command(args: tuple[str, ...], code: int, scratch: Path, pythonpath: Path | None) -> float:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COPS_", "MLFLOW_"))}
    env["HOME"] = str(scratch)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    start = time.perf_counter()
    out = subprocess.run(
        [str(_CLI), *args], cwd=scratch, env=env, capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - start
    if out.returncode != code:
        raise SystemExit(f"cops-sweep {' '.join(args)} exited {out.returncode}: {out.stderr}")
    return wall


def _commands(repeats: int, baseline: Path | None) -> None:
    trees: list[tuple[str, Path | None]] = [("this tree", None)]
    if baseline is not None:
        trees.insert(0, (f"baseline ({baseline})", baseline))
    walls: dict[tuple[str, str], list[float]] = {}
    ratios: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_startup-") as tmp:
        scratch = Path(tmp)
        for _ in range(repeats):
            for tree, pythonpath in trees:
                help_wall = 0.0
                for label, args, code in REFUSALS:
                    wall = _command(args, code, scratch, pythonpath)
                    help_wall = help_wall or wall  # the first command is --help
                    walls.setdefault((tree, label), []).append(wall)
                    ratios.setdefault((tree, label), []).append(wall / help_wall)
    print("\n| code | command | wall s | x `--help` |")
    print("| --- | --- | ---: | ---: |")
    for tree, _ in trees:
        for label, _, _ in REFUSALS:
            wall = statistics.median(walls[tree, label])
            ratio = statistics.median(ratios[tree, label])
            print(f"| {tree} | {label} | {wall:.2f} | {ratio:.1f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="a folder holding an earlier cops (git archive <commit> cops sweeps), timed in the "
        "same rounds",
    )
    parser.add_argument(
        "--only", choices=("imports", "commands"), default=None, help="one of the two tables"
    )
    args = parser.parse_args(argv if argv is not None else [])
    print(f"Machine: {describe()}; median of {args.repeats} rounds.")
    load = os.getloadavg()[0]
    if args.only != "commands":
        _imports(args.repeats)
    if args.only != "imports":
        _commands(args.repeats, args.baseline)
    print(f"\nLoad average (1 min): {load:.1f} at the start, {os.getloadavg()[0]:.1f} at the end.")


if __name__ == "__main__":
    main(sys.argv[1:])
