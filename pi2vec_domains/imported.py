"""The imported-data domain: a team's own logged episodes, with no simulator.

Readers of each format (Minari, the LeRobot v3 layout, the project's Parquet layout) live in
``storage.importers``; they yield ``EpisodeChunk``s that ``ChunkValidator`` checks here before a
row is written, so a bad import fails with a message naming the source and the episode.
Returns come from the user (sidecars, a returns CSV, ``pi2vec measure``), never from rollouts.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from pi2vec_domains.protocol import ROW_COLUMNS, DatasetSpec, EpisodeChunk


class DatasetImportError(ValueError):
    """Imported data that cannot be used; the message names the source, the episode and the fix."""


class ChunkValidator:
    """Checks a stream of chunks against ``spec``: shapes, frame counts, NaN/inf, episode boundaries."""

    def __init__(self, spec: DatasetSpec, source: str):
        self.spec, self.source = spec, source
        self.rows = self.episodes = 0
        self._open_episode: int | None = None  # episode whose last row has not come yet
        self._open_rows = 0
        self._closed: set[int] = set()

    def _fail(self, episode: int, problem: str) -> None:
        raise DatasetImportError(f"{self.source}: episode {episode}: {problem}")

    def check(self, chunk: EpisodeChunk) -> EpisodeChunk:
        n, episode = len(chunk), chunk.episode
        if n == 0:
            self._fail(episode, "an empty chunk (an episode with no frames?)")
        if episode in self._closed:
            self._fail(episode, "appears again after its last row (episode ids must be unique: renumber them)")
        if self._open_episode is not None and episode != self._open_episode:
            self._fail(self._open_episode, f"ends without a last frame before episode {episode} starts "
                       "(episode boundaries are broken: is_last / episode_index)")
        expected = {"states": (n, self.spec.state_dim), "actions": (n, self.spec.action_dim), "rewards": (n,),
                    "is_last": (n,), "is_terminal": (n,)}
        for name, shape in expected.items():
            value = np.asarray(getattr(chunk, name))
            if value.shape != shape:
                self._fail(episode, f"{name} has shape {value.shape}, expected {shape}")
        for name in ("states", "actions", "rewards"):
            value = np.asarray(getattr(chunk, name), dtype=np.float64)
            bad = ~np.isfinite(value)
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                self._fail(episode, f"{name} holds NaN or inf (first at row {row} of the episode's chunk): "
                           "clean or drop that episode before importing")
        missing = sorted(set(self.spec.cameras) - set(chunk.frames))
        if missing:
            self._fail(episode, f"has no frames of camera(s) {missing}")
        for camera, (height, width) in self.spec.cameras.items():
            frames = chunk.frames[camera]
            if len(frames) != n:
                self._fail(episode, f"camera {camera!r} has {len(frames)} frames for {n} rows "
                           "(a truncated or shorter video?)")
            if frames.shape[1:] != (height, width, 3) or frames.dtype != np.uint8:
                self._fail(episode, f"camera {camera!r} frames are {frames.dtype} {frames.shape[1:]}, "
                           f"expected uint8 {(height, width, 3)}")
        is_last, is_terminal = np.asarray(chunk.is_last, bool), np.asarray(chunk.is_terminal, bool)
        if is_last[:-1].any():
            self._fail(episode, "is_last is set before the chunk's final row: split episodes at their last frame")
        if (is_terminal & ~is_last).any():
            self._fail(episode, "is_terminal is set on a row that is not the episode's last")
        final_step = np.asarray(chunk.final_steps())
        if final_step.shape != (n,):
            self._fail(episode, f"final_step has shape {final_step.shape}, expected {(n,)}")
        if (final_step & ~is_last).any():
            self._fail(episode, "final_step is set on a row that is not the episode's last")
        self._open_rows += n
        self.rows += n
        if is_last[-1]:
            if self._open_rows < 2:
                self._fail(episode, "has a single frame: an episode needs at least one transition")
            self._open_episode, self._open_rows = None, 0
            self._closed.add(episode)
            self.episodes += 1
        else:
            self._open_episode = episode
        return chunk

    def finish(self) -> None:
        if self._open_episode is not None:
            self._fail(self._open_episode, "the data ends in the middle of this episode (a truncated file?)")
        if self.episodes == 0:
            raise DatasetImportError(f"{self.source}: holds no episodes")


def validated(chunks: Iterable[EpisodeChunk], validator: ChunkValidator) -> Iterator[EpisodeChunk]:
    """The chunks, each checked before it is yielded, then the end of the stream."""
    for chunk in chunks:
        yield validator.check(chunk)
    validator.finish()


@dataclass
class ImportedDomain:
    """Offline data the user brought: a spec, a stream of chunks, and no simulator.

    ``frame_encodings``: camera -> {"encoding": how the source stored its frames, "lossy": bool};
    ``skipped_features``: source feature -> why it was not imported (e.g. a depth map)."""

    name: str
    spec: DatasetSpec
    chunks: Iterable[EpisodeChunk]
    simulator: None = None
    frame_encodings: dict = field(default_factory=dict)
    skipped_features: dict = field(default_factory=dict)
    row_columns: tuple[str, ...] = ROW_COLUMNS

    def episodes(self) -> Iterator[EpisodeChunk]:
        return validated(self.chunks, ChunkValidator(self.spec, self.name))
