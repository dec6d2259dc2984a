"""Errors raised for bad dataset files and trees."""

from __future__ import annotations

__all__ = ["DataError"]


class DataError(ValueError):
    """A dataset file or tree that cannot be read as expected.

    The message is one line that names the file and what was expected, e.g.
    ``MS2/proj_depth/_2021.../thr/depth/000011.png: expected uint16 PNG, got uint8``.
    """
