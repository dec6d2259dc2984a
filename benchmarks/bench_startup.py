"""Start-up cost of each command: the import of what it loads before its first piece of work.

A command pays its imports in every process: each ``cops-sweep`` call, each worker, each DDP
rank. Per module, a fresh interpreter imports it and reports the import's wall and CPU
seconds (``time.perf_counter`` / ``time.process_time`` around the import, so the
interpreter's own start is left out). The modules are taken in turn, round after round, so
that load from other jobs hits them alike; the median of ``--repeats`` rounds. Training
(``cops.train``) needs Lightning, whose import also loads torchmetrics (and with it
transformers and scipy.signal); using a trained model (eval, predict, export) does not, and
``tests/test_layers.py`` holds that.

Run: ``.venv/bin/python -m benchmarks.bench_startup [--repeats 5]``. It prints a Markdown
table for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv if argv is not None else [])
    times: dict[str, list[tuple[float, float]]] = {m: [] for _, m in COMMANDS}
    for _ in range(args.repeats):
        for _, module in COMMANDS:
            times[module].append(_once(module))
    print(f"Machine: {describe()}; median of {args.repeats} rounds.\n")
    print("| command | module | wall s | CPU s |")
    print("| --- | --- | ---: | ---: |")
    for label, module in COMMANDS:
        wall = statistics.median(w for w, _ in times[module])
        cpu = statistics.median(c for _, c in times[module])
        print(f"| {label} | `{module}` | {wall:.2f} | {cpu:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
