"""Fault points: where the chaos tests make a worker die or lose its connection on purpose.

``COPS_FAULT`` names the faults of a process, comma-separated ``<point>:<action>``:

- ``claimed:kill``: SIGKILL right after a claim commits, before the trial's first heartbeat
  (a SLURM preemption or an OOM kill landing in the claim window);
- ``requeued:drop``: after a re-queue commits, drop the storage's connections and raise a
  lost connection once, as if the reply never came (the retry must not queue a second copy).

Unset (always, outside the tests), ``fault_point`` is one dictionary lookup.
"""

from __future__ import annotations

import os
import signal
from typing import Any

__all__ = ["fault_point"]

_fired: set[str] = set()


def fault_point(point: str, *, engine: Any = None) -> None:
    """Inject the fault ``$COPS_FAULT`` names for ``point``, if any (``drop``: once)."""
    spec = os.environ.get("COPS_FAULT")
    if not spec:
        return
    for item in spec.split(","):
        name, _, action = item.strip().partition(":")
        if name != point:
            continue
        if action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif action == "drop" and point not in _fired:
            _fired.add(point)
            if engine is not None:
                engine.dispose()  # every pooled connection closed: the next call reconnects
            raise ConnectionError(f"fault injected at {point}: connection dropped")
