"""Import offline datasets into the store's layout (``storage.datasets``), streamed and validated.

Accepted sources (docs/DATA.md has a worked example of each):
- ``minari``:  a local Minari dataset (a dataset id under $MINARI_DATASETS_PATH, or its directory),
  read with minari's own API; Box or Dict observations (1-d float entries -> the state, uint8
  [H, W, 3] entries -> cameras).
- ``lerobot``: a local dataset in the LeRobot v3 layout (meta/info.json, meta/episodes/*.parquet,
  data/*.parquet, one MP4 per camera and file), read with pyarrow and PyAV.
- ``parquet``: the project's own layout (steps.parquet + images/<camera>.parquet), written by a
  team from its logs.

Every chunk is checked (the imported domain's ``ChunkValidator``) before it is written; the
directory is written under a temporary name and renamed when complete, so a failed import leaves
the store as it was. The dataset key is a hash of the source's bytes and the importer: importing
the same bytes again is a cache hit (re-verified, not re-read). ``imports/<name>.json`` maps a
user's name to the key; configs refer to the name (``[dataset] imported = "<name>"``); other data
under a taken name needs ``replace=True``. The manifest records how the source stored its frames
(lossy or not), the features left out (depth maps) and where the action bounds came from.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pi2vec_domains.protocol import STATE_INPUT, DatasetSpec, EpisodeChunk, camera_of
from pi2vec_domains.registry import DatasetImportError, ImportedDomain
from storage.datasets import (MANIFEST, DatasetIntegrityError, decode_frames, frame_column,
                              read_manifest, read_steps, verify_dataset)
from storage.dataset_writer import write_dataset
from storage.files import sha256_file, sha256_json
from storage.import_names import read_import_entry, write_import_entry

IMPORTERS = ("minari", "lerobot", "parquet")
CHUNK_ROWS = 256  # rows held in memory at once, per camera
IMPORTER_VERSION = 2  # part of the key: a changed reader re-imports (2: LeRobot final steps, bounds, frames)
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
OWNER_LOCK = ".import-owner.lock"  # flocked by the import filling a temp directory, for as long as it runs
STALE_UNLOCKED_SECONDS = 3600.0  # a temp directory without an owner lock older than this is stale
LOSSLESS_CODECS = {"ffv1", "png", "rawvideo", "huffyuv", "utvideo", "qtrle"}


class DatasetNameTakenError(DatasetImportError):
    """The name already points at other data, and the import did not ask to replace it."""


Progress = Callable[[int, float], None]  # (rows written, seconds since start)


def source_digest(path: Path) -> str:
    """sha256 over a file's or a directory's files (relative names and contents), streamed."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return sha256_json([[str(p.relative_to(path)) if p != path else p.name, sha256_file(p)] for p in files])


@contextlib.contextmanager
def _owned(temp: Path) -> Iterator[None]:
    """Hold an flock on ``temp/OWNER_LOCK`` while the import fills ``temp`` (the kernel drops it when the
    process dies, kill -9 included). The lock file is flocked before it gets its name, so a cleaner
    never sees it unlocked while its owner lives; it is removed before ``temp`` is renamed into place."""
    pending = temp / f"{OWNER_LOCK}.new"
    with open(pending, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        handle.write(f"pid {os.getpid()}\n")
        handle.flush()
        os.rename(pending, temp / OWNER_LOCK)
        try:
            yield
        finally:
            with contextlib.suppress(FileNotFoundError):
                (temp / OWNER_LOCK).unlink()


def _owner_alive(lock: Path) -> bool:
    try:
        handle = open(lock, "a")
    except OSError:
        return True  # cannot tell: keep it
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
        return False


def remove_stale_import_dirs(store: str | Path) -> list[Path]:
    """Remove ``datasets/.imported-*.tmp`` directories left by a killed import: those whose owner lock
    nobody holds, and those without one (an older pi2vec's) untouched for STALE_UNLOCKED_SECONDS.
    A running import holds its lock, so concurrent imports never remove each other's directory."""
    removed = []
    for temp in sorted((Path(store) / "datasets").glob(".imported-*.tmp")):
        if not temp.is_dir():
            continue
        lock = temp / OWNER_LOCK
        if lock.is_file():
            if _owner_alive(lock):
                continue
        elif time.time() - temp.stat().st_mtime < STALE_UNLOCKED_SECONDS:
            continue
        shutil.rmtree(temp, ignore_errors=True)
        removed.append(temp)
    return removed


def _runs_on_dataset(store: str | Path, key: str) -> list[dict]:
    """Completed runs whose ranking read Ψ computed on dataset ``key`` (none when the store has no catalog)."""
    if not (Path(store) / "pi2vec.duckdb").is_file():
        return []
    from storage.catalog import Catalog

    return Catalog(store).runs_on_dataset(key)


def import_dataset(store: str | Path, kind: str, source: str | Path, name: str,
                   progress: Progress | None = None, replace: bool = False,
                   demonstrations: list[int] | None = None) -> dict:
    """Validate and import ``source`` as ``name``; return key, path, rows, episodes, spec, ``cached``,
    ``frames`` (camera -> encoding, lossy), ``skipped_features``, ``action_bounds_from``, ``removed_temp``
    (stale temp directories removed), ``replaced`` (the entry ``name`` pointed at before, with the
    runs that used it, or None) and ``demonstrations``.

    ``demonstrations``: the episodes whose logged actions are demonstrations (the action-MSE baseline's
    reference); None: the name's earlier mark of the same data, else the source's (an ``is_demonstration``
    column of our Parquet layout), else none. Recorded in the name's entry, not in the data: a
    new mark re-imports nothing and keeps every cache entry.

    Raises DatasetImportError (bad data: the store is unchanged), DatasetNameTakenError (``name`` holds
    other data and ``replace`` is False) or FileNotFoundError.
    """
    if kind not in IMPORTERS:
        raise DatasetImportError(f"unknown importer {kind!r}: choose one of {list(IMPORTERS)}")
    if not NAME_PATTERN.match(name):
        raise DatasetImportError(f"dataset name {name!r}: use letters, digits, '.', '_' or '-' (at most 64)")
    path = Path(source) if kind != "minari" else minari_path(source)
    if not path.exists():
        raise FileNotFoundError(f"{kind} dataset {str(source)!r} does not exist: check the path")
    removed_temp = remove_stale_import_dirs(store)
    digest = source_digest(path)
    key = f"imported-{sha256_json([kind, IMPORTER_VERSION, digest])[:16]}"
    previous = read_import_entry(store, name)
    if previous is not None and previous.get("key") != key and not replace:
        older = previous.get("importer_version", 1) < IMPORTER_VERSION and previous.get("source") == str(path.resolve())
        what = (f"the data an older importer (version {previous.get('importer_version', 1)}) read from this source; "
                f"version {IMPORTER_VERSION} reads it differently (docs/DATA.md)" if older else
                f"other data ({previous.get('kind')} {previous.get('source')})")
        raise DatasetNameTakenError(
            f"dataset name {name!r} already holds {what}, as {previous.get('key')}; this import would be {key}: "
            f"import under another --name, or pass --replace to point {name!r} at the new data "
            "(the runs on the old data are then marked superseded)")
    source_mark = parquet_demonstrations(path) if kind == "parquet" else None  # validated before any write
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
        started = time.perf_counter()
        declared = {} if domain.spec.action_bounds is None else {"action_bounds_from": "the source's action space"}
        write_dataset(final, key, domain, "rgb", {
            **declared, "frames": domain.frame_encodings, "skipped_features": domain.skipped_features,
            "source": {"kind": kind, "path": str(path.resolve()), "importer_version": IMPORTER_VERSION}},
            progress=None if progress is None else lambda rows: progress(rows, time.perf_counter() - started),
            hold=_owned)
    manifest = read_manifest(final)
    if demonstrations is None and previous is not None and previous.get("key") == key:
        demonstrations = previous.get("demonstrations")
    if demonstrations is None:
        demonstrations = source_mark
    if demonstrations is not None:
        demonstrations = checked_demonstrations(final, demonstrations, name)
    replaced = None
    if previous is not None and previous.get("key") != key:
        from storage.catalog import Catalog

        runs = _runs_on_dataset(store, previous["key"])
        if runs:  # before the name moves: a kill in between leaves no run serving the old Ψ
            Catalog(store).supersede_runs([r["run_id"] for r in runs])
        replaced = {**previous, "runs": runs}
    entry = {"name": name, "key": key, "kind": kind, "source": str(path.resolve()), "rows": manifest["rows"],
             "episodes": manifest["episodes"], "spec": manifest["spec"], "frames": manifest.get("frames", {}),
             "skipped_features": manifest.get("skipped_features", {}), "source_sha256": digest,
             "importer_version": IMPORTER_VERSION, "demonstrations": demonstrations}
    write_import_entry(store, entry)
    return {**entry, "path": str(final), "cached": cached, "action_bounds_from": manifest.get("action_bounds_from"),
            "removed_temp": [str(p) for p in removed_temp], "replaced": replaced}


def checked_demonstrations(dataset: Path, episodes: list[int], name: str) -> list[int]:
    """The marked episodes, sorted; DatasetImportError naming those the imported data lacks."""
    present = np.unique(read_steps(dataset)["episode"])
    wanted = sorted({int(e) for e in episodes})
    unknown = sorted(set(wanted) - set(present.tolist()))
    if unknown or not wanted:
        raise DatasetImportError(f"--demonstrations: dataset {name!r} has no episode(s) {unknown or '(none given)'} "
                                 f"(its episodes are {present.min()}..{present.max()}): list episode ids it has")
    return wanted


def parse_episode_list(text: str) -> list[int]:
    """'0-5,9' -> [0, 1, 2, 3, 4, 5, 9]; DatasetImportError naming the bad part."""
    episodes: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        low, dash, high = part.partition("-")
        try:
            first, last = int(low), int(high) if dash else int(low)
        except ValueError:
            raise DatasetImportError(f"--demonstrations {text!r}: {part!r} is not an episode id or a range "
                                     "like 0-5") from None
        if first < 0 or last < first:
            raise DatasetImportError(f"--demonstrations {text!r}: {part!r} is not a range of episode ids >= 0")
        episodes.update(range(first, last + 1))
    if not episodes:
        raise DatasetImportError(f"--demonstrations {text!r}: list episode ids, e.g. 0-5,9")
    return sorted(episodes)


def parquet_demonstrations(path: Path) -> list[int] | None:
    """The episodes an ``is_demonstration`` column of our Parquet layout marks (None without the column).
    The mark is per episode: an episode whose rows disagree is refused, naming it."""
    steps_file = path / "steps.parquet"
    if not steps_file.is_file() or "is_demonstration" not in _parquet_schema(steps_file, str(path)).names:
        return None
    table = _read_parquet(steps_file, f"parquet dataset {path}", ["episode", "is_demonstration"])
    if not pa.types.is_boolean(table.schema.field("is_demonstration").type):
        raise DatasetImportError(f"parquet dataset {path}: column 'is_demonstration' is "
                                 f"{table.schema.field('is_demonstration').type}; it must be bool (docs/DATA.md)")
    episode = table.column("episode").to_numpy()
    flag = table.column("is_demonstration").to_numpy(zero_copy_only=False).astype(bool)
    marked, unmarked = set(episode[flag].tolist()), set(episode[~flag].tolist())
    mixed = sorted(marked & unmarked)
    if mixed:
        raise DatasetImportError(f"parquet dataset {path}: is_demonstration differs within episode(s) {mixed[:5]}: "
                                 "mark whole episodes")
    return sorted(int(e) for e in marked) or None  # a column with no episode marked marks none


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
    jpeg = bool(getattr(dataset.storage, "jpeg_encoding", False))  # minari >= 0.5.3 defaults to JPEG
    encodings = {camera: {"encoding": "JPEG (minari jpeg_encoding)" if jpeg else "raw uint8", "lossy": jpeg}
                 for camera in cameras}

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

    return ImportedDomain(source, spec, chunks(), frame_encodings=encodings)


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
                if frame.format.name.startswith("gray"):
                    raise DatasetImportError(f"video {path} of camera {key!r} holds {frame.format.name} frames "
                                             "(a depth map?), not colour: flag it is_depth_map in meta/info.json")
                yield float(frame.time), frame.to_ndarray(format="rgb24")
    except av.error.FFmpegError as error:
        raise DatasetImportError(f"video {path} of camera {key!r} cannot be decoded ({error}): "
                                 "the file is truncated or not an MP4") from None


def _video_stream_format(path: Path) -> tuple[str, str] | None:
    """(codec, pixel format) of an MP4's first video stream, or None if it cannot be opened."""
    import av

    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            return stream.codec.canonical_name, str(stream.codec_context.pix_fmt or "")
    except (av.error.FFmpegError, IndexError):
        return None


def _lerobot_depth_reason(feature: dict) -> str | None:
    """Why a video feature is not an RGB camera (lerobot's depth flag, a grey pixel format, 1 channel), or None."""
    info = feature.get("info") or {}
    video_info = feature.get("video_info") if isinstance(feature.get("video_info"), dict) else {}
    if info.get("is_depth_map") or info.get("video.is_depth_map") or video_info.get("video.is_depth_map"):
        return "a depth map (is_depth_map in meta/info.json)"
    pix_fmt = str(info.get("video.pix_fmt") or video_info.get("video.pix_fmt") or "")
    if pix_fmt.startswith("gray"):
        return f"a single-channel {pix_fmt} video (a depth map?)"
    dims = dict(zip(feature.get("names") or ["height", "width", "channels"], feature.get("shape", [])))
    channels = dims.get("channels", dims.get("channel", 3))
    if int(channels) != 3:
        return f"a {channels}-channel video"
    return None


def _read_parquet(file: Path, source: str, columns=None) -> pa.Table:
    try:
        return pq.read_table(file, columns=columns)
    except (pa.ArrowException, OSError) as error:
        raise DatasetImportError(f"{source}: {file} is not a readable Parquet file ({type(error).__name__}: "
                                 f"{error}): truncated, empty or not Parquet") from None


def _numeric_column(table: pa.Table, column: str, file: Path, source: str, integer: bool = False) -> np.ndarray:
    """A numeric column (scalars or 1-element lists) as numpy; a message naming file and column otherwise."""
    kind = table.schema.field(column).type
    values = table.column(column).combine_chunks()
    if pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind):
        kind, values = kind.value_type, values.flatten()
    wanted = pa.types.is_integer(kind) if integer else (pa.types.is_integer(kind) or pa.types.is_floating(kind)
                                                        or pa.types.is_boolean(kind))
    if not wanted or len(values) != table.num_rows:
        raise DatasetImportError(f"{source}: {file}: column {column!r} is {table.schema.field(column).type}; "
                                 f"expected {'an integer' if integer else 'a number'} per row")
    return values.to_numpy(zero_copy_only=False)


def _vector_column(table: pa.Table, column: str, file: Path, source: str, width: int) -> np.ndarray:
    kind = table.schema.field(column).type
    if not ((pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind) or pa.types.is_large_list(kind))
            and (pa.types.is_floating(kind.value_type) or pa.types.is_integer(kind.value_type))):
        raise DatasetImportError(f"{source}: {file}: column {column!r} is {kind}; expected a list of numbers per row")
    values = table.column(column).combine_chunks().flatten().to_numpy(zero_copy_only=False)
    if values.size != table.num_rows * width:
        raise DatasetImportError(f"{source}: {file}: column {column!r} holds {values.size} numbers for "
                                 f"{table.num_rows} rows; meta/info.json says {width} per row")
    return np.asarray(values, np.float32).reshape(table.num_rows, width)


def _lerobot_terminal_column(features: dict) -> tuple[list[str], Callable[[dict], bool]]:
    """Columns that say whether an episode's last frame ended it in a terminal state, and how to read them
    (``next.terminated``; else ``next.done`` and not ``next.truncated``; else ``next.done``; else never)."""
    if "next.terminated" in features:
        return ["next.terminated"], lambda last: bool(last["next.terminated"])
    if "next.done" in features and "next.truncated" in features:
        return ["next.done", "next.truncated"], lambda last: bool(last["next.done"]) and not bool(last["next.truncated"])
    if "next.done" in features:
        return ["next.done"], lambda last: bool(last["next.done"])
    return [], lambda last: False


def read_lerobot(path: Path) -> ImportedDomain:
    source = f"lerobot dataset {path}"
    info = _lerobot_info(path)
    features = info.get("features", {})
    for required in (STATE_INPUT, "action"):
        if required not in features:
            raise DatasetImportError(f"{source}: meta/info.json features have no {required!r} "
                                     f"(features: {sorted(features)})")
    image_keys = [k for k, v in features.items() if v.get("dtype") == "image"]
    if image_keys:
        raise DatasetImportError(f"{source}: features {image_keys} are stored as images in Parquet; "
                                 "only videos (dtype 'video') are read: re-encode them as videos")
    skipped = {}
    for key, feature in features.items():
        if feature.get("dtype") == "video" and _lerobot_depth_reason(feature):
            skipped[key] = (f"{_lerobot_depth_reason(feature)}: not imported, pi2vec's image encoders take RGB "
                            "(the other cameras are)")
    video_keys = [k for k, v in features.items() if v.get("dtype") == "video" and k not in skipped]
    cameras = {}
    for key in video_keys:
        shape = features[key]["shape"]
        names = features[key].get("names") or ["height", "width", "channels"]
        dims = dict(zip(names, shape))
        cameras[_camera_name(key)] = (int(dims.get("height", shape[0])), int(dims.get("width", shape[1])))
    has_reward = "next.reward" in features
    state_dim, action_dim = int(features[STATE_INPUT]["shape"][0]), int(features["action"]["shape"][0])
    spec = DatasetSpec(state_dim, action_dim, cameras, None, has_reward)
    episode_files = sorted((path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not episode_files:
        raise DatasetImportError(f"{source} has no meta/episodes/chunk-*/file-*.parquet")
    tables = [_read_parquet(f, source) for f in episode_files]
    try:
        episodes = pa.concat_tables(tables, promote_options="permissive").to_pylist()
    except pa.ArrowException as error:
        raise DatasetImportError(f"{source}: the files of meta/episodes have incompatible columns ({error})") from None
    for needed in ("episode_index", "length", "data/chunk_index", "data/file_index",
                   *(f"videos/{k}/{c}" for k in video_keys
                     for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"))):
        if episodes and needed not in episodes[0]:
            raise DatasetImportError(f"{source}: meta/episodes ({episode_files[0]}...) has no column {needed!r}")
    episodes.sort(key=lambda e: e["episode_index"])
    data_template = info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
    video_template = info.get("video_path", "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    terminal_columns, is_terminal = _lerobot_terminal_column(features)
    columns = [STATE_INPUT, "action", "episode_index", *(["next.reward"] if has_reward else []), *terminal_columns]

    def video_file(episode, key) -> Path:
        return path / video_template.format(video_key=key, chunk_index=episode[f"videos/{key}/chunk_index"],
                                            file_index=episode[f"videos/{key}/file_index"])

    encodings = {}
    for key in video_keys:
        probed = _video_stream_format(video_file(episodes[0], key)) if episodes else None
        codec, pix_fmt = probed or (str((features[key].get("info") or {}).get("video.codec", "unknown")),
                                    str((features[key].get("info") or {}).get("video.pix_fmt", "")))
        lossy = codec not in LOSSLESS_CODECS or pix_fmt.startswith(("yuv420", "yuv422", "yuv411", "nv12"))
        encodings[_camera_name(key)] = {"encoding": f"{codec} video, {pix_fmt or 'unknown pixel format'}",
                                        "lossy": lossy}

    def data_file(episode):
        file = path / data_template.format(chunk_index=episode["data/chunk_index"],
                                           file_index=episode["data/file_index"])
        if not file.is_file():
            raise DatasetImportError(f"{source}: episode {episode['episode_index']}: data file {file} is missing")
        return file

    def load(file: Path) -> dict:
        """The numeric columns of one data file (small beside the videos), type-checked."""
        table = _read_parquet(file, source)
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            raise DatasetImportError(f"{source}: {file} has no column(s) {missing} (meta/info.json lists them)")
        return {"episode_index": _numeric_column(table, "episode_index", file, source, integer=True),
                STATE_INPUT: _vector_column(table, STATE_INPUT, file, source, state_dim),
                "action": _vector_column(table, "action", file, source, action_dim),
                **{c: _numeric_column(table, c, file, source) for c in columns[3:]}}

    def chunks() -> Iterator[EpisodeChunk]:
        loaded_file, table = None, None
        decoders: dict[str, tuple[Path, Iterator]] = {}
        for episode in episodes:
            index, length = int(episode["episode_index"]), int(episode["length"])
            file = data_file(episode)
            if file != loaded_file:
                loaded_file, table = file, load(file)
            rows = np.flatnonzero(table["episode_index"] == index)
            if len(rows) != length:
                raise DatasetImportError(f"{source}: episode {index}: {file} holds {len(rows)} frames, "
                                         f"meta/episodes says {length}")
            states, actions = table[STATE_INPUT][rows], table["action"][rows]
            rewards = (np.asarray(table["next.reward"][rows], np.float32) if has_reward
                       else np.zeros(length, np.float32))
            terminal = is_terminal({c: table[c][rows[-1]] for c in terminal_columns})
            video_parts = {}
            for key in video_keys:
                video = video_file(episode, key)
                if not video.is_file():
                    raise DatasetImportError(f"{source}: episode {index}: video {video} of camera {key!r} is missing")
                if key not in decoders or decoders[key][0] != video:
                    decoders[key] = (video, _video_frames(video, key))
                video_parts[key] = (decoders[key][1], float(episode[f"videos/{key}/from_timestamp"]),
                                    float(episode[f"videos/{key}/to_timestamp"]))
            yield from _lerobot_episode(index, states, actions, rewards, terminal, video_parts,
                                        float(info.get("fps", 30)), source)

    return ImportedDomain(source, spec, chunks(), frame_encodings=encodings, skipped_features=skipped)


def _lerobot_episode(index, states, actions, rewards, terminal, video_parts, fps, source) -> Iterator[EpisodeChunk]:
    """One LeRobot episode in chunks: N frames are N rows, every row keeps its action and ``next.reward``;
    the last row is a final step (its next state was not recorded), terminal if the data says so.
    Frames are pulled from each camera's decoder in order, and frame i must sit at from_timestamp + i / fps
    (within half a frame) and before to_timestamp."""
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
                           is_last & terminal, frames, final_step=is_last.copy())


# --- the project's own Parquet layout -----------------------------------------------------------

def read_own_parquet(path: Path) -> ImportedDomain:
    source = f"parquet dataset {path}"
    steps_file = path / "steps.parquet"
    if not steps_file.is_file():
        raise DatasetImportError(f"{source} has no steps.parquet (docs/DATA.md describes the layout)")
    schema = _parquet_schema(steps_file, source)
    required = ("episode", "observation", "action", "is_last")
    missing = [c for c in required if c not in schema.names]
    if missing:
        raise DatasetImportError(f"{source}: {steps_file} lacks column(s) {missing} (it has {schema.names})")
    for column in ("observation", "action"):
        kind = schema.field(column).type
        if not (pa.types.is_fixed_size_list(kind) and (pa.types.is_floating(kind.value_type)
                                                       or pa.types.is_integer(kind.value_type))):
            raise DatasetImportError(f"{source}: {steps_file}: column {column!r} must be a fixed-size list of floats, "
                                     f"got {kind}")
    column_kinds = {"episode": ("an integer", pa.types.is_integer), "is_last": ("bool", pa.types.is_boolean),
                    "is_terminal": ("bool", pa.types.is_boolean), "final_step": ("bool", pa.types.is_boolean),
                    "reward": ("a number", lambda t: pa.types.is_floating(t) or pa.types.is_integer(t))}
    for column, (wanted, accepts) in column_kinds.items():
        if column in schema.names and not accepts(schema.field(column).type):
            raise DatasetImportError(f"{source}: {steps_file}: column {column!r} is {schema.field(column).type}; "
                                     f"it must be {wanted} (docs/DATA.md lists the column types)")
    has_reward = "reward" in schema.names
    camera_files = sorted((path / "images").glob("*.parquet")) if (path / "images").is_dir() else []
    cameras, frame_columns = {}, {}
    for file in camera_files:
        try:
            frame_columns[file.stem] = frame_column(_parquet_schema(file, source))
        except ValueError as error:
            if isinstance(error, DatasetImportError):
                raise
            raise DatasetImportError(f"{source}: {file}: {error}") from None
        kind, shape = frame_columns[file.stem]
        first = next(_batches(file, source, 1, [kind]), None)
        if first is None or first.num_rows == 0:
            raise DatasetImportError(f"{source}: {file} holds no frames")
        try:
            cameras[file.stem] = decode_frames(first.column(0), kind, shape).shape[1:3]
        except (ValueError, OSError) as error:
            raise DatasetImportError(f"{source}: {file}: the first frame cannot be decoded ({error})") from None
    spec = DatasetSpec(schema.field("observation").type.list_size, schema.field("action").type.list_size,
                       cameras, None, has_reward)
    columns = [c for c in ("episode", "observation", "action", "reward", "is_last", "is_terminal", "final_step")
               if c in schema.names]
    encodings = {camera: {"encoding": "PNG" if frame_columns[camera][0] == "png" else "raw uint8 RGB", "lossy": False}
                 for camera in cameras}

    def chunks() -> Iterator[EpisodeChunk]:
        images = {f.stem: _batches(f, source, CHUNK_ROWS, [frame_columns[f.stem][0]]) for f in camera_files}
        pending = {camera: [] for camera in images}
        for batch in _batches(steps_file, source, CHUNK_ROWS, columns):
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
            final_step = get["final_step"].to_numpy(zero_copy_only=False) if "final_step" in get else np.zeros(n, bool)
            if any(get[c].null_count for c in get if c != "reward"):
                column = next(c for c in get if c != "reward" and get[c].null_count)
                raise DatasetImportError(f"{source}: {steps_file}: column {column!r} has empty (null) values")
            states = get["observation"].flatten().to_numpy().reshape(n, -1).astype(np.float32)
            actions = get["action"].flatten().to_numpy().reshape(n, -1).astype(np.float32)
            rewards = (get["reward"].to_numpy(zero_copy_only=False).astype(np.float32) if has_reward
                       else np.zeros(n, np.float32))
            # a batch can span episodes: cut it at episode changes and after every last row
            cuts = np.union1d(np.flatnonzero(np.diff(episode)) + 1, np.flatnonzero(is_last[:-1]) + 1)
            for lo, hi in zip([0, *cuts], [*cuts, n]):
                yield EpisodeChunk(int(episode[lo]), states[lo:hi], actions[lo:hi], rewards[lo:hi], is_last[lo:hi],
                                   is_terminal[lo:hi], {c: f[lo:hi] for c, f in frames.items()}, final_step[lo:hi])
        for camera, stream in images.items():
            if sum(map(len, pending[camera])) or next(stream, None) is not None:
                raise DatasetImportError(f"{source}: images/{camera}.parquet has more frames than steps.parquet has rows")

    return ImportedDomain(source, spec, chunks(), frame_encodings=encodings)


def _parquet_schema(file: Path, source: str) -> pa.Schema:
    try:
        return pq.read_schema(file)
    except (pa.ArrowException, OSError) as error:
        raise DatasetImportError(f"{source}: {file} is not a readable Parquet file ({type(error).__name__}: {error}): "
                                 "truncated, empty (0 bytes) or not Parquet") from None


def _batches(file: Path, source: str, size: int, columns: list[str]) -> Iterator[pa.RecordBatch]:
    """Record batches of ``file``; a damaged row group fails naming the file."""
    try:
        yield from pq.ParquetFile(file).iter_batches(batch_size=size, columns=columns)
    except (pa.ArrowException, OSError) as error:
        raise DatasetImportError(f"{source}: {file} cannot be read past a damaged part ({type(error).__name__}: "
                                 f"{error}): the file is truncated or corrupt") from None


READERS = {"minari": read_minari, "lerobot": read_lerobot, "parquet": read_own_parquet}
