"""Datasets (MS2, ViViD, and a synthetic all-day set written in their layouts)."""

from cops.data.batch import CONDITIONS, Batch, Sample, valid_mask

__all__ = ["CONDITIONS", "Batch", "Sample", "valid_mask"]
