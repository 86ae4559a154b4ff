"""Names of imported datasets: ``<store>/imports/<name>.json`` -> the dataset's key (no pyarrow: read by
`pi2vec status` and by the tasks that open an imported dataset)."""

from __future__ import annotations

import json
from pathlib import Path

from storage.files import write_json


def write_import_entry(store: str | Path, entry: dict) -> None:
    write_json(Path(store) / "imports" / f"{entry['name']}.json", entry)


def read_import_entry(store: str | Path, name: str) -> dict | None:
    """The entry of ``name``, or None when the name is free."""
    entry_file = Path(store) / "imports" / f"{name}.json"
    return json.loads(entry_file.read_text()) if entry_file.is_file() else None


def imported_dataset_path(store: str | Path, name: str) -> Path:
    """The directory of the dataset imported as ``name`` (raises FileNotFoundError with the fix)."""
    entry_file = Path(store) / "imports" / f"{name}.json"
    if not entry_file.is_file():
        known = sorted(p.stem for p in (Path(store) / "imports").glob("*.json"))
        raise FileNotFoundError(f"no dataset imported as {name!r} in {store} (imported: {known or 'none'}): "
                                f"run `pi2vec import minari|lerobot|parquet SOURCE --name {name}` first")
    return Path(store) / "datasets" / json.loads(entry_file.read_text())["key"]


def imported_datasets(store: str | Path) -> list[dict]:
    """Every name entry of the store, by name."""
    return [json.loads(p.read_text()) for p in sorted((Path(store) / "imports").glob("*.json"))]
