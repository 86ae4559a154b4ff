"""Input checks that say what was expected (never bare asserts: they vanish under -O)."""

from __future__ import annotations

import numpy as np


def check_rank(name: str, array, rank: int) -> None:
    """Raise ValueError unless ``array`` has exactly ``rank`` dimensions."""
    ndim = getattr(array, "ndim", None)
    if ndim != rank:
        shape = getattr(array, "shape", type(array).__name__)
        raise ValueError(f"{name} must be a {rank}-D array, got shape {shape}")


def check_finite(name: str, array) -> None:
    """Raise ValueError when ``array`` holds NaN or infinite values."""
    values = np.asarray(array)
    if values.dtype.kind in "fc" and not np.isfinite(values).all():
        bad = int((~np.isfinite(values)).sum())
        raise ValueError(f"{name} holds {bad} NaN/infinite value(s): clean or drop them before this step")


def check_not_empty(name: str, array) -> None:
    """Raise ValueError for an empty array."""
    if len(array) == 0:
        raise ValueError(f"{name} is empty: pass at least one row")
