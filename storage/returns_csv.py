"""A returns CSV: the user's measured returns of checkpoints (``pi2vec add --returns returns.csv``).

    checkpoint,return
    ckpt/step-1000.pt2,412.5
    ckpt/step-1000.pt2,398.0      # several rows of one checkpoint: one per episode
    ckpt/step-2000.pt2,530.1

Columns ``checkpoint`` and ``return`` are required; others are ignored. Checkpoint paths are
relative to the CSV's folder unless absolute. The file is checked whole before anything is
recorded: one bad row rejects it, naming the line and the field (a path that is not a checkpoint
file, e.g. ``../../../../etc/passwd``, is a bad row).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from pi2vec_domains.checkpoint_files import checkpoint_file_problem

REQUIRED = ("checkpoint", "return")


class ReturnsFileError(ValueError):
    """A returns CSV that cannot be used; the message names the file, the line and the fix."""


def read_returns_csv(path: str | Path) -> dict[Path, list[float]]:
    """checkpoint path (resolved) -> its episode returns, in file order."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"returns file {str(path)!r} does not exist: check the path")
    with open(path, newline="", encoding="utf-8-sig") as handle:  # -sig: spreadsheets write a BOM
        reader = csv.DictReader(handle)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise ReturnsFileError(f"{path}: no column(s) {missing} in the header {header}; "
                                   "the first line must name at least: checkpoint,return")
        reader.fieldnames = header
        returns: dict[Path, list[float]] = {}
        for line, row in enumerate(reader, start=2):
            reference = (row.get("checkpoint") or "").strip()
            text = (row.get("return") or "").strip()
            if not reference:
                raise ReturnsFileError(f"{path}, line {line}: field 'checkpoint' is empty")
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ReturnsFileError(f"{path}, line {line}: field 'return' is {text!r}, not a finite number")
            checkpoint = Path(reference) if Path(reference).is_absolute() else path.parent / reference
            if not checkpoint.is_file():
                raise ReturnsFileError(f"{path}, line {line}: checkpoint {reference!r} does not exist "
                                       f"(relative paths start at {path.parent})")
            problem = checkpoint_file_problem(checkpoint.resolve())
            if problem:  # e.g. ../../../../etc/passwd: never registered, never retried
                raise ReturnsFileError(f"{path}, line {line}: checkpoint {reference!r} is refused: {problem}")
            returns.setdefault(checkpoint.resolve(), []).append(value)
    if not returns:
        raise ReturnsFileError(f"{path} holds no rows: one line per measured episode, checkpoint,return")
    return returns
