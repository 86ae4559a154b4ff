"""Cross-validated rows kept in the store, so a run whose measured policies and representations did not
change takes them instead of cross-validating again (``study.run_study``'s ``memo``).

One JSON file per row under ``<store>/study-rows/<code>/``, named by the row's content key
(``study.study_row_key``); ``code`` is the digest of the study's code, so a change to it starts
afresh. A file that does not parse is a miss and is rewritten.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, MutableMapping
from pathlib import Path

import numpy as np

from pi2vec_core.evaluation import CVResult, MetricSummary
from storage.files import atomic_file

DIRECTORY = "study-rows"


def result_to_plain(result: CVResult) -> dict:
    return {"per_fold": {name: values.tolist() for name, values in result.per_fold.items()},
            "summary": {name: vars(summary) for name, summary in result.summary.items()},
            "predictions": result.predictions.tolist(), "chosen": list(result.chosen)}


def result_from_plain(plain: dict) -> CVResult:
    return CVResult({name: np.asarray(values, dtype=float) for name, values in plain["per_fold"].items()},
                    {name: MetricSummary(**summary) for name, summary in plain["summary"].items()},
                    np.asarray(plain["predictions"], dtype=float), tuple(plain["chosen"]))


class StoredStudyRows(MutableMapping):
    """Row key -> CVResult, backed by ``<store>/study-rows/<code>/<key>.json``."""

    def __init__(self, store: str | Path, code: str):
        self.directory = Path(store) / DIRECTORY / code[:16]
        self.hits = 0

    def _path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def __getitem__(self, key: str) -> CVResult:
        try:
            result = result_from_plain(json.loads(self._path(key).read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            raise KeyError(key) from None
        self.hits += 1
        return result

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and self._path(key).is_file()

    def __setitem__(self, key: str, result: CVResult) -> None:
        with atomic_file(self._path(key), "w") as handle:
            json.dump(result_to_plain(result), handle)

    def __delitem__(self, key: str) -> None:
        self._path(key).unlink()

    def __iter__(self) -> Iterator[str]:
        return (path.stem for path in self.directory.glob("*.json"))

    def __len__(self) -> int:
        return sum(1 for _ in self)
