"""The one exception root of ``cops``, and its kinds.

Every error that means "this input cannot be used" (a config, a spec, a dataset file, a storage
URL, a tracking URI) is a ``CopsError``. It carries what a person needs to fix it as structured
attributes, and its message is built from them as one line::

    sweeps/x.yaml: cells[2].grid.loss.contrastive.n: empty grid
    ^ source       ^ field                          ^ detail

The CLI catches ``CopsError`` alone, prints that line and exits 2; it may show ``field`` as
the command-line flag that set it (``--source``), which the library never names. Code that
adds context (the file a config came from, the cell it belongs to) calls ``located`` rather
than editing the message text.

This module imports nothing: every layer of the package can raise these errors.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "CopsError",
    "DataError",
    "PreflightError",
    "SpecError",
    "StaleTrialError",
    "StorageError",
    "TrackingError",
]


class CopsError(Exception):
    """Bad input to ``cops``: one line naming where (``source``), what (``field``), and why.

    Args:
        detail: what was wrong and what was expected, e.g. ``expected uint16 PNG, got uint8``.
        source: the file, spec or URL the input came from (``sweeps/x.yaml [synthetic]``).
        field: the dotted field or setting inside it (``loss.contrastive.n``, ``storage``).
    """

    #: Further errors of the same input, one line each (all of a spec's validation errors).
    more: tuple[str, ...] = ()

    def __init__(self, detail: str, *, source: str | None = None, field: str | None = None):
        self.detail = " ".join(str(detail).split("\n"))
        self.source = source
        self.field = field
        super().__init__(self.message)

    @property
    def message(self) -> str:
        """``source: field: detail``, leaving out the parts that are None."""
        return ": ".join(p for p in (self.source, self.field, self.detail) if p)

    def __str__(self) -> str:
        return self.message

    def __reduce__(self) -> tuple[object, ...]:
        # Keyword-only attributes survive pickling (a worker process reporting an error).
        return (_rebuild, (type(self), self.detail, self.source, self.field))

    def located(self, *, source: str | None = None, field: str | None = None) -> CopsError:
        """The same error, of the same kind, with ``source`` (and/or ``field``) replaced."""
        return _rebuild(
            type(self),
            self.detail,
            self.source if source is None else source,
            self.field if field is None else field,
        )


def _rebuild(
    kind: type[CopsError], detail: str, source: str | None, field: str | None
) -> CopsError:
    error = kind.__new__(kind)
    CopsError.__init__(error, detail, source=source, field=field)
    return error


class ConfigError(CopsError, ValueError):
    """A training configuration that cannot be used (a key, a value, a preset)."""


class SpecError(ConfigError):
    """A sweep spec that cannot be used; ``source`` is its file, ``field`` the spec field."""


class DataError(CopsError, ValueError):
    """A dataset file or tree that cannot be read as expected; ``source`` is the file."""


class StorageError(CopsError):
    """An Optuna storage URL that cannot be used (bad scheme, unreachable, missing)."""


class TrackingError(CopsError):
    """An MLflow tracking URI that cannot be used."""


class StaleTrialError(CopsError):
    """A trial whose cell is no longer in the spec (its base or profile changed)."""


class PreflightError(CopsError):
    """What a sweep would need and does not have (data, pseudo-depth, files, devices), found
    before anything is enqueued: one line per problem, each with its fix (``problems``)."""

    def __init__(
        self,
        detail: str,
        *,
        source: str | None = None,
        field: str | None = None,
        problems: tuple[str, ...] = (),
    ):
        super().__init__(detail, source=source, field=field)
        self.problems = problems or (self.detail,)

    def __reduce__(self) -> tuple[object, ...]:
        return (_rebuild_preflight, (self.detail, self.source, self.field, self.problems))


def _rebuild_preflight(
    detail: str, source: str | None, field: str | None, problems: tuple[str, ...]
) -> PreflightError:
    return PreflightError(detail, source=source, field=field, problems=problems)
