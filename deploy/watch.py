"""Watch a checkpoint directory and emit one "checkpoint landed" event per new content.

A file counts once it is completely written: its size and mtime are unchanged across two
scans, and its name is not a temporary one (leading dot, or .tmp / .part / .partial suffix;
write to such a name and rename when done). The sha256s already announced are kept in a
state file, so the same content never triggers twice, even after a restart or a rename.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pi2vec_domains.checkpoint_files import CHECKPOINT_SUFFIXES
from storage.files import sha256_file, write_json

EVENT = "pi2vec.checkpoint.landed"
TEMPORARY_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload")
PATTERN = "*.pt*"  # TorchScript .pt and torch.export .pt2


@dataclass(frozen=True)
class Landed:
    path: Path
    sha256: str


def checkpoint_event(landed: Landed) -> tuple[str, dict[str, str]]:
    """(event name, resource) of a landed checkpoint; the deployment trigger reads the path label."""
    return EVENT, {
        "prefect.resource.id": f"pi2vec.checkpoint.{landed.sha256[:16]}",
        "prefect.resource.name": landed.path.name,
        "pi2vec.checkpoint.path": str(landed.path.resolve()),
        "pi2vec.checkpoint.sha256": landed.sha256,
    }


class CheckpointWatcher:
    def __init__(self, directory: str | Path, state_file: str | Path, pattern: str = PATTERN):
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise FileNotFoundError(f"watched directory {self.directory} does not exist: create it or pass another")
        self.state_file = Path(state_file)
        self.pattern = pattern
        self._last_seen: dict[Path, tuple[int, int]] = {}
        self._hashed: dict[Path, tuple[tuple[int, int], str]] = {}  # a file unchanged since is not hashed again
        self.announced: set[str] = self._announced_on_disk()

    def scan(self, persist: bool = True) -> list[Landed]:
        """New, completely written checkpoints since the last scan (announces each content once).
        ``persist=False``: the caller saves the state (``save``) once it has acted on them, and
        ``forget``s those it could not act on, so that the next scan offers them again."""
        landed, current = [], {}
        for path in sorted(self.directory.glob(self.pattern)):
            if (path.name.startswith(".") or path.name.endswith(TEMPORARY_SUFFIXES)
                    or (self.pattern == PATTERN and path.suffix not in CHECKPOINT_SUFFIXES)):
                continue
            try:
                if not path.is_file():
                    continue
                stat = path.stat()
                signature = (stat.st_size, stat.st_mtime_ns)
                current[path] = signature
                if stat.st_size == 0 or self._last_seen.get(path) != signature:
                    continue  # still being written (or empty): look again next scan
                hashed = self._hashed.get(path)
                sha = hashed[1] if hashed and hashed[0] == signature else sha256_file(path)
            except OSError:  # moved or deleted between the listing and the read: not landed
                current.pop(path, None)
                continue
            self._hashed[path] = (signature, sha)
            if sha in self.announced:
                continue
            self.announced.add(sha)
            landed.append(Landed(path, sha))
        self._last_seen = current
        self._hashed = {p: h for p, h in self._hashed.items() if p in current}
        if landed and persist:
            self.save()
        return landed

    def forget(self, items: list[Landed]) -> None:
        """Offer ``items`` again on the next scan (their flow runs could not be created)."""
        self.announced.difference_update(item.sha256 for item in items)

    def save(self) -> None:
        """Write the announced contents, merged with what another watcher of the store wrote since."""
        self.announced |= self._announced_on_disk()
        write_json(self.state_file, {"announced": sorted(self.announced)})

    def _announced_on_disk(self) -> set[str]:
        return set(json.loads(self.state_file.read_text()).get("announced", [])) if self.state_file.is_file() else set()

    def run(self, emit: Callable[[Landed], None], interval: float = 2.0, duration: float | None = None,
            max_events: int | None = None) -> int:
        """Scan every ``interval`` s, calling ``emit`` per landed checkpoint; returns how many were emitted."""
        started, emitted = time.monotonic(), 0
        while True:
            for item in self.scan():
                emit(item)
                emitted += 1
                if max_events is not None and emitted >= max_events:
                    return emitted
            if duration is not None and time.monotonic() - started >= duration:
                return emitted
            time.sleep(interval)
