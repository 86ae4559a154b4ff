"""Import offline datasets into the store's layout (``storage.datasets``), streamed and validated.

Accepted sources (docs/DATA.md has a worked example of each):
- ``minari``:  a local Minari dataset (a dataset id under $MINARI_DATASETS_PATH, or its directory),
  read with minari's own API; Box or Dict observations (1-d float entries -> the state, uint8
  [H, W, 3] entries -> cameras).
- ``lerobot``: a local dataset in the LeRobot v3 layout (meta/info.json, meta/episodes/*.parquet,
  data/*.parquet, one MP4 per camera and file), read with pyarrow and PyAV.
- ``parquet``: the project's own layout (steps.parquet + images/<camera>.parquet), written by a
  team from its logs.

Every chunk is checked (``pi2vec_core.domains.imported.ChunkValidator``) before it is written; the
directory is written under a temporary name and renamed when complete, so a failed import leaves
the store as it was. The dataset key is a hash of the source's bytes and the importer: importing
the same bytes again is a cache hit (re-verified, not re-read). ``imports/<name>.json`` maps a
user's name to the key; configs refer to the name (``[dataset] imported = "<name>"``).
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pi2vec_core.domains import STATE_INPUT, DatasetSpec, EpisodeChunk, camera_of
from pi2vec_core.domains.imported import DatasetImportError, ImportedDomain
from storage.datasets import (FORMAT_VERSION, MANIFEST, DatasetIntegrityError, decode_frames, frame_column,
                              read_manifest, verify_dataset)
from storage.files import atomic_directory, sha256_file, sha256_json, write_json
from storage.import_names import write_import_entry

IMPORTERS = ("minari", "lerobot", "parquet")
CHUNK_ROWS = 256  # rows held in memory at once, per camera
IMPORTER_VERSION = 1  # part of the key: a changed reader re-imports
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

STEPS_COLUMNS = [("episode", pa.int32()), ("step", pa.int32()), ("reward", pa.float32()), ("is_first", pa.bool_()),
                 ("is_last", pa.bool_()), ("is_terminal", pa.bool_())]


def images_schema(height: int, width: int) -> pa.Schema:
    """Raw RGB frames, zstd-compressed by Parquet: ~10x faster to write than PNG and about as small."""
    return pa.schema([("episode", pa.int32()), ("step", pa.int32()), ("rgb", pa.binary(height * width * 3))],
                     metadata={"height": str(height), "width": str(width)})

Progress = Callable[[int, float], None]  # (rows written, seconds since start)


def steps_schema(spec: DatasetSpec) -> pa.Schema:
    return pa.schema([*STEPS_COLUMNS[:2], ("observation", pa.list_(pa.float32(), spec.state_dim)),
                      ("action", pa.list_(pa.float32(), spec.action_dim)), *STEPS_COLUMNS[2:]])


def source_digest(path: Path) -> str:
    """sha256 over a file's or a directory's files (relative names and contents), streamed."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return sha256_json([[str(p.relative_to(path)) if p != path else p.name, sha256_file(p)] for p in files])


class _StepsWriter:
    """Writes chunks to steps.parquet and images/<camera>.parquet, row-aligned."""

    def __init__(self, directory: Path, spec: DatasetSpec):
        (directory / "images").mkdir()
        self.spec = spec
        self.steps = pq.ParquetWriter(directory / "steps.parquet", steps_schema(spec))
        self.images = {c: pq.ParquetWriter(directory / "images" / f"{c}.parquet", images_schema(*hw),
                                           compression="zstd", compression_level=1)
                       for c, hw in spec.cameras.items()}
        self.step_in_episode: dict[int, int] = {}

    def write(self, chunk: EpisodeChunk) -> None:
        n = len(chunk)
        first = self.step_in_episode.get(chunk.episode, 0)
        step = np.arange(first, first + n, dtype=np.int32)
        self.step_in_episode[chunk.episode] = first + n
        episode = pa.array(np.full(n, chunk.episode, np.int32))
        self.steps.write_table(pa.Table.from_arrays([
            episode, pa.array(step),
            pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(chunk.states, np.float32).ravel()), self.spec.state_dim),
            pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(chunk.actions, np.float32).ravel()), self.spec.action_dim),
            pa.array(np.asarray(chunk.rewards, np.float32)), pa.array(step == 0),
            pa.array(np.asarray(chunk.is_last, bool)), pa.array(np.asarray(chunk.is_terminal, bool)),
        ], schema=steps_schema(self.spec)))
        for camera, writer in self.images.items():
            frames = np.ascontiguousarray(chunk.frames[camera], np.uint8)
            rgb = pa.FixedSizeBinaryArray.from_buffers(writer.schema.field("rgb").type, n,
                                                       [None, pa.py_buffer(frames.tobytes())])
            writer.write_table(pa.Table.from_arrays([episode, pa.array(step), rgb], schema=writer.schema))

    def close(self) -> None:
        self.steps.close()
        for writer in self.images.values():
            writer.close()


def import_dataset(store: str | Path, kind: str, source: str | Path, name: str,
                   progress: Progress | None = None) -> dict:
    """Validate and import ``source`` as ``name``; return key, path, rows, episodes, spec and ``cached``.

    Raises DatasetImportError (bad data: the store is unchanged) or FileNotFoundError.
    """
    if kind not in IMPORTERS:
        raise DatasetImportError(f"unknown importer {kind!r}: choose one of {list(IMPORTERS)}")
    if not NAME_PATTERN.match(name):
        raise DatasetImportError(f"dataset name {name!r}: use letters, digits, '.', '_' or '-' (at most 64)")
    path = Path(source) if kind != "minari" else minari_path(source)
    if not path.exists():
        raise FileNotFoundError(f"{kind} dataset {str(source)!r} does not exist: check the path")
    key = f"imported-{sha256_json([kind, IMPORTER_VERSION, source_digest(path)])[:16]}"
    final = Path(store) / "datasets" / key
    cached = (final / MANIFEST).is_file()
    if cached:
        try:
            verify_dataset(final)
        except DatasetIntegrityError:  # the store's copy was damaged: set it aside, import again
            final.rename(final.with_name(f".{final.name}.damaged-{time.time_ns()}"))
            cached = False
    if not cached:
        domain = READERS[kind](path)
        started, rows = time.perf_counter(), 0
        with atomic_directory(final) as temp:
            writer = _StepsWriter(temp, domain.spec)
            try:
                for chunk in domain.episodes():
                    writer.write(chunk)
                    rows += len(chunk)
                    if progress is not None:
                        progress(rows, time.perf_counter() - started)
            finally:
                writer.close()
            files = sorted(temp.rglob("*.parquet"))
            write_json(temp / MANIFEST, {
                "format_version": FORMAT_VERSION, "key": key, "rows": rows,
                "episodes": int(pq.read_table(temp / "steps.parquet", columns=["is_last"]).column(0).to_numpy().sum()),
                "spec": domain.spec.to_dict(),
                "source": {"kind": kind, "path": str(path.resolve()), "importer_version": IMPORTER_VERSION},
                "files": {str(p.relative_to(temp)): {"sha256": sha256_file(p), "bytes": p.stat().st_size} for p in files},
            })
    manifest = read_manifest(final)
    entry = {"name": name, "key": key, "kind": kind, "source": str(path.resolve()), "rows": manifest["rows"],
             "episodes": manifest["episodes"], "spec": manifest["spec"]}
    write_import_entry(store, entry)
    return {**entry, "path": str(final), "cached": cached}


def _chunks(episode: int, states, actions, rewards, terminal_last: bool, frames: dict) -> Iterator[EpisodeChunk]:
    """One episode (T + 1 rows, arrays already in the row layout) cut into chunks of CHUNK_ROWS."""
    n = len(states)
    for start in range(0, n, CHUNK_ROWS):
        stop = min(start + CHUNK_ROWS, n)
        is_last = np.zeros(stop - start, bool)
        is_last[-1] = stop == n
        yield EpisodeChunk(episode, states[start:stop], actions[start:stop], rewards[start:stop], is_last,
                           is_last & terminal_last, {c: f[start:stop] for c, f in frames.items()})


# --- Minari -------------------------------------------------------------------------------------

def minari_path(source: str | Path) -> Path:
    """A Minari dataset directory (holding data/) from its path or its dataset id."""
    path = Path(source)
    if (path / "data").is_dir():
        return path
    from minari.storage.datasets_root_dir import get_dataset_path

    return get_dataset_path(str(source))


def _minari_layout(space, source: str):
    """(state keys, camera keys, state dim) of a Box or Dict observation space."""
    from gymnasium import spaces

    entries = dict(space.spaces) if isinstance(space, spaces.Dict) else {None: space}
    state_keys, camera_keys, state_dim = [], [], 0
    for key, sub in sorted(entries.items(), key=lambda kv: str(kv[0])):
        if not isinstance(sub, spaces.Box):
            raise DatasetImportError(f"{source}: observation {key!r} is a {type(sub).__name__} space; "
                                     "only Box entries (vectors or uint8 images) can be imported")
        if len(sub.shape) == 3 and sub.shape[-1] == 3 and sub.dtype == np.uint8:
            camera_keys.append(key)
        elif len(sub.shape) == 1:
            state_keys.append(key)
            state_dim += sub.shape[0]
        else:
            raise DatasetImportError(f"{source}: observation {key!r} has shape {sub.shape}; "
                                     "expected a vector or a uint8 [H, W, 3] image")
    if not state_keys:
        raise DatasetImportError(f"{source}: no vector observation to use as {STATE_INPUT!r}")
    return state_keys, camera_keys, state_dim


def _camera_name(key) -> str:
    key = str(key)
    return camera_of(key) or key


def read_minari(path: Path) -> ImportedDomain:
    from gymnasium import spaces
    from minari import MinariDataset

    source = f"minari dataset {path}"
    try:
        dataset = MinariDataset(path / "data")
    except Exception as error:
        raise DatasetImportError(f"{source} cannot be opened by minari ({type(error).__name__}: {error})") from None
    state_keys, camera_keys, state_dim = _minari_layout(dataset.observation_space, source)
    action_space = dataset.action_space
    if not (isinstance(action_space, spaces.Box) and len(action_space.shape) == 1):
        raise DatasetImportError(f"{source}: actions are {action_space}; only continuous Box actions can be imported")
    bounds = (float(np.min(action_space.low)), float(np.max(action_space.high)))
    cameras = {_camera_name(k): tuple(dataset.observation_space[k].shape[:2]) for k in camera_keys}
    spec = DatasetSpec(state_dim, int(action_space.shape[0]), cameras,
                       bounds if all(np.isfinite(bounds)) else None, True)

    def chunks() -> Iterator[EpisodeChunk]:
        for index, episode in enumerate(dataset.iterate_episodes()):
            observations = episode.observations
            pick = (lambda k: observations[k]) if isinstance(observations, dict) else (lambda k: observations)
            states = np.concatenate([np.asarray(pick(k), np.float32) for k in state_keys], axis=1)
            frames = {_camera_name(k): np.asarray(pick(k), np.uint8) for k in camera_keys}
            rows = len(states)
            actions = np.zeros((rows, spec.action_dim), np.float32)
            rewards = np.zeros(rows, np.float32)
            actions[: len(episode.actions)] = np.asarray(episode.actions, np.float32).reshape(-1, spec.action_dim)
            rewards[: len(episode.rewards)] = np.asarray(episode.rewards, np.float32)
            terminal = bool(np.asarray(episode.terminations)[-1]) if len(episode.terminations) else False
            yield from _chunks(index, states, actions, rewards, terminal, frames)

    return ImportedDomain(source, spec, chunks())


# --- LeRobot v3 ---------------------------------------------------------------------------------

def _lerobot_info(path: Path) -> dict:
    info_file = path / "meta" / "info.json"
    if not info_file.is_file():
        raise DatasetImportError(f"lerobot dataset {path} has no meta/info.json: is it a LeRobot v3 dataset root?")
    info = json.loads(info_file.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetImportError(f"lerobot dataset {path}: codebase_version {version!r}; only the v3 layout is read "
                                 "(convert v2 datasets with lerobot's convert_dataset_v21_to_v30)")
    return info


def _video_frames(path: Path, key: str) -> Iterator[tuple[float, np.ndarray]]:
    """(timestamp, uint8 [H, W, 3]) of every frame of one MP4, decoded in order with PyAV."""
    import av

    try:
        with av.open(str(path)) as container:
            for frame in container.decode(video=0):
                yield float(frame.time), frame.to_ndarray(format="rgb24")
    except av.error.FFmpegError as error:
        raise DatasetImportError(f"video {path} of camera {key!r} cannot be decoded ({error}): "
                                 "the file is truncated or not an MP4") from None


def read_lerobot(path: Path) -> ImportedDomain:
    source = f"lerobot dataset {path}"
    info = _lerobot_info(path)
    features = info.get("features", {})
    for required in (STATE_INPUT, "action"):
        if required not in features:
            raise DatasetImportError(f"{source}: meta/info.json features have no {required!r} "
                                     f"(features: {sorted(features)})")
    video_keys = [k for k, v in features.items() if v.get("dtype") == "video"]
    image_keys = [k for k, v in features.items() if v.get("dtype") == "image"]
    if image_keys:
        raise DatasetImportError(f"{source}: features {image_keys} are stored as images in Parquet; "
                                 "only videos (dtype 'video') are read: re-encode them as videos")
    cameras = {}
    for key in video_keys:
        shape = features[key]["shape"]
        names = features[key].get("names") or ["height", "width", "channels"]
        dims = dict(zip(names, shape))
        cameras[_camera_name(key)] = (int(dims.get("height", shape[0])), int(dims.get("width", shape[1])))
    has_reward = "next.reward" in features
    spec = DatasetSpec(int(features[STATE_INPUT]["shape"][0]), int(features["action"]["shape"][0]), cameras,
                       None, has_reward)
    episode_files = sorted((path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not episode_files:
        raise DatasetImportError(f"{source} has no meta/episodes/chunk-*/file-*.parquet")
    episodes = pa.concat_tables([pq.read_table(f) for f in episode_files]).to_pylist()
    episodes.sort(key=lambda e: e["episode_index"])
    data_template = info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
    video_template = info.get("video_path", "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    columns = [STATE_INPUT, "action", "episode_index"] + (["next.reward"] if has_reward else [])

    def data_file(episode):
        file = path / data_template.format(chunk_index=episode["data/chunk_index"],
                                           file_index=episode["data/file_index"])
        if not file.is_file():
            raise DatasetImportError(f"{source}: episode {episode['episode_index']}: data file {file} is missing")
        return file

    def chunks() -> Iterator[EpisodeChunk]:
        loaded_file, table = None, None
        decoders: dict[str, tuple[Path, Iterator]] = {}
        for episode in episodes:
            index, length = int(episode["episode_index"]), int(episode["length"])
            file = data_file(episode)
            if file != loaded_file:  # numeric columns of one data file (small beside the videos)
                loaded_file, table = file, pq.read_table(file, columns=columns)
                table_episode = table.column("episode_index").to_numpy()
            rows = np.flatnonzero(table_episode == index)
            if len(rows) != length:
                raise DatasetImportError(f"{source}: episode {index}: {file} holds {len(rows)} frames, "
                                         f"meta/episodes says {length}")
            part = table.take(pa.array(rows))
            states = np.asarray(part.column(STATE_INPUT).to_pylist(), np.float32).reshape(length, -1)
            actions = np.asarray(part.column("action").to_pylist(), np.float32).reshape(length, -1)
            rewards = (np.asarray(part.column("next.reward").to_numpy(zero_copy_only=False), np.float32)
                       if has_reward else np.zeros(length, np.float32))
            video_parts = {}
            for key in video_keys:
                video = path / video_template.format(video_key=key, chunk_index=episode[f"videos/{key}/chunk_index"],
                                                     file_index=episode[f"videos/{key}/file_index"])
                if not video.is_file():
                    raise DatasetImportError(f"{source}: episode {index}: video {video} of camera {key!r} is missing")
                if key not in decoders or decoders[key][0] != video:
                    decoders[key] = (video, _video_frames(video, key))
                video_parts[key] = (decoders[key][1], float(episode[f"videos/{key}/from_timestamp"]),
                                    float(episode[f"videos/{key}/to_timestamp"]))
            yield from _lerobot_episode(index, states, actions, rewards, video_parts, float(info.get("fps", 30)), source)

    return ImportedDomain(source, spec, chunks())


def _lerobot_episode(index, states, actions, rewards, video_parts, fps, source) -> Iterator[EpisodeChunk]:
    """One LeRobot episode in chunks: N frames are N rows (the last row's action and reward are dropped,
    the layout's last row holds s_T only); frames are pulled from each camera's decoder in order, and
    frame i must sit at from_timestamp + i / fps (within half a frame) and before to_timestamp."""
    n = len(states)
    for start in range(0, n, CHUNK_ROWS):
        stop = min(start + CHUNK_ROWS, n)
        frames = {}
        for key, (decoder, begin, end) in video_parts.items():
            taken = []
            for _ in range(stop - start):
                item = next(decoder, None)
                if item is None:
                    break  # the video ran out before the episode did: the validator names it
                expected = begin + (start + len(taken)) / fps
                if abs(item[0] - expected) >= 0.5 / fps or item[0] >= end - 0.5 / fps:
                    raise DatasetImportError(
                        f"{source}: episode {index}: camera {key!r} frame {start + len(taken)} is at {item[0]:.3f} s, "
                        f"expected {expected:.3f} s within the episode's [{begin:.3f}, {end:.3f}) s: the video "
                        "and meta/episodes disagree (a dropped or extra frame?)")
                taken.append(item[1])
            frames[_camera_name(key)] = np.stack(taken) if taken else np.zeros((0, 1, 1, 3), np.uint8)
        is_last = np.zeros(stop - start, bool)
        is_last[-1] = stop == n
        yield EpisodeChunk(index, states[start:stop], actions[start:stop], rewards[start:stop], is_last,
                           np.zeros(stop - start, bool), frames)


# --- the project's own Parquet layout -----------------------------------------------------------

def read_own_parquet(path: Path) -> ImportedDomain:
    source = f"parquet dataset {path}"
    steps_file = path / "steps.parquet"
    if not steps_file.is_file():
        raise DatasetImportError(f"{source} has no steps.parquet (docs/DATA.md describes the layout)")
    schema = pq.read_schema(steps_file)
    required = ("episode", "observation", "action", "is_last")
    missing = [c for c in required if c not in schema.names]
    if missing:
        raise DatasetImportError(f"{source}: steps.parquet lacks column(s) {missing} (it has {schema.names})")
    for column in ("observation", "action"):
        if not pa.types.is_fixed_size_list(schema.field(column).type):
            raise DatasetImportError(f"{source}: column {column!r} must be a fixed-size list of floats, "
                                     f"got {schema.field(column).type}")
    has_reward = "reward" in schema.names
    camera_files = sorted((path / "images").glob("*.parquet")) if (path / "images").is_dir() else []
    cameras, frame_columns = {}, {}
    for file in camera_files:
        try:
            frame_columns[file.stem] = frame_column(pq.read_schema(file))
        except ValueError as error:
            raise DatasetImportError(f"{source}: {file}: {error}") from None
        kind, shape = frame_columns[file.stem]
        first = next(pq.ParquetFile(file).iter_batches(batch_size=1, columns=[kind]), None)
        if first is None or first.num_rows == 0:
            raise DatasetImportError(f"{source}: {file} holds no frames")
        try:
            cameras[file.stem] = decode_frames(first.column(0), kind, shape).shape[1:3]
        except (ValueError, OSError) as error:
            raise DatasetImportError(f"{source}: {file}: the first frame cannot be decoded ({error})") from None
    spec = DatasetSpec(schema.field("observation").type.list_size, schema.field("action").type.list_size,
                       cameras, None, has_reward)
    columns = [c for c in ("episode", "observation", "action", "reward", "is_last", "is_terminal") if c in schema.names]

    def chunks() -> Iterator[EpisodeChunk]:
        images = {f.stem: pq.ParquetFile(f).iter_batches(batch_size=CHUNK_ROWS, columns=[frame_columns[f.stem][0]])
                  for f in camera_files}
        pending = {camera: [] for camera in images}
        for batch in pq.ParquetFile(steps_file).iter_batches(batch_size=CHUNK_ROWS, columns=columns):
            n = batch.num_rows
            get = {name: batch.column(i) for i, name in enumerate(batch.schema.names)}
            frames = {}
            for camera, stream in images.items():
                while sum(map(len, pending[camera])) < n:
                    more = next(stream, None)
                    if more is None:
                        break
                    try:
                        pending[camera].append(decode_frames(more.column(0), *frame_columns[camera]))
                    except (ValueError, OSError) as error:
                        raise DatasetImportError(f"{source}: images/{camera}.parquet: a frame cannot be decoded "
                                                 f"({type(error).__name__}: {error})") from None
                held = np.concatenate(pending[camera]) if pending[camera] else np.zeros((0, 1, 1, 3), np.uint8)
                frames[camera], pending[camera] = held[:n], [held[n:]]
            episode = get["episode"].to_numpy()
            is_last = get["is_last"].to_numpy(zero_copy_only=False)
            is_terminal = get["is_terminal"].to_numpy(zero_copy_only=False) if "is_terminal" in get else np.zeros(n, bool)
            states = get["observation"].flatten().to_numpy().reshape(n, -1).astype(np.float32)
            actions = get["action"].flatten().to_numpy().reshape(n, -1).astype(np.float32)
            rewards = (get["reward"].to_numpy(zero_copy_only=False).astype(np.float32) if has_reward
                       else np.zeros(n, np.float32))
            # a batch can span episodes: cut it at episode changes and after every last row
            cuts = np.union1d(np.flatnonzero(np.diff(episode)) + 1, np.flatnonzero(is_last[:-1]) + 1)
            for lo, hi in zip([0, *cuts], [*cuts, n]):
                yield EpisodeChunk(int(episode[lo]), states[lo:hi], actions[lo:hi], rewards[lo:hi], is_last[lo:hi],
                                   is_terminal[lo:hi], {c: f[lo:hi] for c, f in frames.items()})
        for camera, stream in images.items():
            if sum(map(len, pending[camera])) or next(stream, None) is not None:
                raise DatasetImportError(f"{source}: images/{camera}.parquet has more frames than steps.parquet has rows")

    return ImportedDomain(source, spec, chunks())


READERS = {"minari": read_minari, "lerobot": read_lerobot, "parquet": read_own_parquet}
