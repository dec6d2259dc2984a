"""Small helpers that every layer shares; each has exactly one home here.

- ``Frozen``: the base of every config, spec and table model (frozen, unknown keys rejected);
- ``validation_error``: a pydantic ``ValidationError`` as one ``CopsError`` line, with one
  field-path syntax everywhere (``cells[2].grid.loss.contrastive.n``, ``data.crop[0]``);
- ``write_atomic``: a file written whole or not at all;
- ``file_lock``: an exclusive ``fcntl`` lock on a file beside the thing it guards;
- ``json_hash``: a stable short hash of JSON data (configs, specs, cells);
- ``mask_url`` and ``sqlite_path``: URLs as printed (passwords hidden) and as SQLite files.

This module imports nothing of ``cops`` but ``cops.errors``; sqlalchemy loads on use.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from cops.errors import CopsError

__all__ = [
    "Frozen",
    "field_path",
    "file_lock",
    "json_hash",
    "mask_url",
    "sqlite_path",
    "validation_error",
    "write_atomic",
]

E = TypeVar("E", bound=CopsError)


class Frozen(BaseModel):
    """A pydantic model that is immutable and rejects keys it does not declare."""

    model_config = ConfigDict(frozen=True, extra="forbid")


# Parts of a pydantic error location that name no field: discriminated-union tags
# (``explicit_cell``, ``int``), and validator wrappers (``function-after[...]``).
_UNION_TAGS = frozenset({"explicit_cell", "grid_cell", "int", "float", "choice"})


def field_path(loc: tuple[Any, ...], *, prefix: str = "") -> str:
    """A pydantic error location as a dotted path with list indices in brackets.

    ``("cells", 2, "grid_cell", "grid")`` -> ``cells[2].grid``; ``prefix`` comes first
    (``table`` -> ``table.columns[0].key``). An empty location is ``prefix`` or ``<root>``.
    """
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _UNION_TAGS or str(part).startswith("function-"):
            continue
        else:
            out += f".{part}" if out else str(part)
    return out or "<root>"


def validation_error(
    exc: ValidationError, kind: type[E], *, source: str | None, prefix: str = ""
) -> E:
    """The first error of ``exc`` as one ``kind`` error: ``source: field: message``.

    An unknown key reads ``unknown key``; further errors are counted in its line and kept,
    each as its own line, in its ``more`` (which the CLI prints after it).
    """
    errors = [_one(err, kind, source=source, prefix=prefix) for err in exc.errors()]
    first = errors[0]
    if len(errors) == 1:
        return first
    error = kind(
        f"{first.detail} (and {len(errors) - 1} more)", source=first.source, field=first.field
    )
    error.more = tuple(e.message for e in errors[1:])  # the CLI prints each on its own line
    return error


def _one(err: Any, kind: type[E], *, source: str | None, prefix: str) -> E:
    if err["type"] == "extra_forbidden":
        message = "unknown key"
    elif err["type"] == "union_tag_invalid":
        message = "unknown kind"
    else:
        message = str(err["msg"]).removeprefix("Value error, ")
    return kind(message, source=source, field=field_path(tuple(err["loc"]), prefix=prefix))


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``path`` through a temporary file in its folder and a rename: never half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``fcntl`` lock on ``path`` (created if missing) for the block.

    Guards what two processes on one host may create at once: a fresh SQLite file's tables,
    a synthetic dataset. ``fcntl`` locks are released by the kernel when a process dies.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def json_hash(data: Any, *, length: int = 12) -> str:
    """The first ``length`` hex digits of SHA-256 over canonical JSON (sorted keys)."""
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def mask_url(url: str) -> str:
    """The URL with any password replaced by ``***``, for printing."""
    if "@" not in url:  # no user:password@ part; and a refused URL need not load SQLAlchemy
        return url
    try:
        from sqlalchemy.engine import make_url

        parsed = make_url(url)
    except Exception:  # not an SQLAlchemy URL: mask anything that looks like user:pass@
        head, sep, tail = url.partition("@")
        if sep and "://" in head and ":" in head.split("://", 1)[1]:
            scheme, cred = head.split("://", 1)
            return f"{scheme}://{cred.split(':', 1)[0]}:***@{tail}"
        return url
    if parsed.password is None:
        return url
    return parsed.render_as_string(hide_password=True)


def sqlite_path(url: str) -> Path | None:
    """The database file of a ``sqlite:///`` URL, or None for another backend or in-memory."""
    if not url.startswith("sqlite:"):
        return None
    from sqlalchemy.engine import make_url

    database = make_url(url).database
    if not database or database == ":memory:":
        return None
    return Path(database)
