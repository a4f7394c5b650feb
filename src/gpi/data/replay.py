"""Reader for Diffusion Policy's replay-buffer format (zarr format 2).

Layout: `data/<key>` arrays of equal length N (state, action, img, ...),
`meta/episode_ends` (E,) exclusive end index of each episode. Both a
directory store (`*.zarr`) and a zip store (`*.zarr.zip`) are read;
`write_replay_buffer` writes a directory store (zarr format 2, Blosc-zstd
as the published file), atomically. `read_dp_zarr` reads a store as a `DemoSet`
(the "dp-zarr" reader of `gpi.data.load_demos`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.data.types import DataError, DemoSet, reads_data, split_episodes, step_array
from gpi.io import replace_folder

__all__ = [
    "ReplayBuffer",
    "ReplayBufferError",
    "array_sha256",
    "is_dp_zarr",
    "read_dp_zarr",
    "read_replay_buffer",
    "replay_buffer_attrs",
    "write_replay_buffer",
    "lowdim_sha256",
]


class ReplayBufferError(DataError):
    """The store is not a valid replay buffer; the message says what is wrong."""


@dataclass(frozen=True)
class ReplayBuffer:
    """Flat arrays plus episode boundaries, as stored."""

    data: dict[str, np.ndarray]
    episode_ends: np.ndarray
    path: str

    @property
    def n_episodes(self) -> int:
        return int(self.episode_ends.size)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1])

    def episodes(self, key: str) -> list[np.ndarray]:
        """The array `key` split into episodes."""
        starts = np.concatenate([[0], self.episode_ends[:-1]])
        return [self.data[key][s:e] for s, e in zip(starts, self.episode_ends)]


def _open_group(path: Path):
    import zarr

    if not path.exists():
        raise ReplayBufferError(f"{path}: no such file or folder")
    try:
        if path.is_file():
            store = zarr.storage.ZipStore(str(path), mode="r")
            return zarr.open_group(store=store, mode="r")
        return zarr.open_group(str(path), mode="r")
    except Exception as exc:  # zarr raises several types for a non-store
        raise ReplayBufferError(f"{path}: not a zarr store ({exc})") from None


def _array(group, path: Path, key: str):
    """The zarr array `key`, every chunk present (zarr reads a missing chunk as its
    fill value, silently)."""
    try:
        arr = group[key]
    except KeyError:
        parent = key.rsplit("/", 1)[0] if "/" in key else ""
        try:
            have = sorted(group[parent].keys()) if parent else sorted(group.keys())
        except Exception:
            have = []
        raise ReplayBufferError(f"{path}: missing key {key}; {parent or '/'} has {have}") from None
    try:
        have, want = arr.nchunks_initialized, arr.nchunks
    except Exception as exc:
        raise ReplayBufferError(f"{path}: {key}: unreadable ({exc})") from None
    if have != want:
        raise ReplayBufferError(
            f"{path}: {key}: {want - have} of its {want} chunks are missing "
            "(a truncated or partial copy)"
        )
    if path.is_dir():
        _check_blosc_chunks(path, key)
    return arr


def _check_blosc_chunks(path: Path, key: str) -> None:
    """Each Blosc chunk file as long as its header says: Blosc decodes a cut-short
    chunk without an error, into whatever memory held (measured: a chunk cut to 13
    bytes read as 1e-310s), so a truncated copy must be caught here."""
    folder = path / key
    try:
        meta = json.loads((folder / ".zarray").read_text())
    except (OSError, ValueError):
        return  # not a v2 array folder: zarr's own checks stand
    if not isinstance(meta, dict) or (meta.get("compressor") or {}).get("id") != "blosc":
        return
    sep = meta.get("dimension_separator", ".")
    for f in folder.iterdir():
        if f.name.startswith(".") or (sep == "/" and f.is_dir()):
            continue
        with open(f, "rb") as fh:
            head = fh.read(16)
        size = f.stat().st_size
        # Blosc's 16-byte header: version, versionlz, flags, typesize, then uint32 LE
        # nbytes, blocksize and cbytes (the whole chunk's size, header included)
        cbytes = int.from_bytes(head[12:16], "little") if len(head) == 16 else -1
        if cbytes != size:
            raise ReplayBufferError(f"{path}: {key}: chunk {f.name} is damaged ({size} bytes, "
                                    f"its Blosc header says {cbytes})")  # fmt: skip


def _read(arr, path: Path, key: str, rows: slice = slice(None)) -> np.ndarray:
    try:
        return np.asarray(arr[rows])
    except Exception as exc:  # blosc and zarr raise many kinds for a damaged chunk
        raise ReplayBufferError(
            f"{path}: {key}: a chunk is damaged ({type(exc).__name__}: {exc})"
        ) from None


def array_sha256(path: str | Path, key: str) -> str:
    """SHA-256 of the whole array `key` as little-endian bytes in C order, read chunk
    by chunk (bounded memory); errors name the damaged or missing chunk's array."""
    path = Path(path)
    arr = _array(_open_group(path), path, key)
    h = hashlib.sha256()
    step = max(1, arr.chunks[0]) if arr.ndim else 1
    rows = arr.shape[0] if arr.ndim else 1
    for i in range(0, rows, step):
        block = _read(arr, path, key, slice(i, i + step)) if arr.ndim else _read(arr, path, key)
        h.update(np.ascontiguousarray(block).astype(block.dtype.newbyteorder("<")).tobytes())
    return h.hexdigest()


@reads_data("dp-zarr")
def read_replay_buffer(
    path: str | Path, keys: tuple[str, ...] = ("state", "action")
) -> ReplayBuffer:
    """Read `data/<key>` for each key and `meta/episode_ends`, with checks.

    Errors name the missing key, the mismatched lengths, or the bad
    episode boundary.
    """
    path = Path(path)
    group = _open_group(path)
    key = "meta/episode_ends"
    ends = _read(_array(group, path, key), path, key)
    if ends.dtype.kind not in "iu":  # a float end would be truncated to another episode
        if ends.dtype.kind != "f" or not np.all(np.isfinite(ends) & (ends == np.rint(ends))):
            raise ReplayBufferError(f"{path}: meta/episode_ends holds {ends.dtype} values; "
                                    "expected integer step counts")  # fmt: skip
    ends = ends.astype(np.int64)
    data = {}
    for key in keys:
        data[key] = _read(_array(group, path, f"data/{key}"), path, f"data/{key}")
    if ends.ndim != 1 or ends.size == 0:
        raise ReplayBufferError(f"{path}: meta/episode_ends must be a non-empty 1-D array")
    steps = np.diff(np.concatenate([[0], ends]))
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise ReplayBufferError(
            f"{path}: meta/episode_ends is not increasing at episode {i} "
            f"({int(ends[i - 1]) if i else 0} -> {int(ends[i])})"
        )
    for key, arr in data.items():
        if arr.shape[0] != ends[-1]:
            raise ReplayBufferError(
                f"{path}: data/{key} has {arr.shape[0]} steps, "
                f"meta/episode_ends says {int(ends[-1])}"
            )
    return ReplayBuffer(data=data, episode_ends=ends, path=str(path))


def lowdim_sha256(state: np.ndarray, action: np.ndarray) -> str:
    """SHA-256 of state then action as little-endian float32 bytes (the content check)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(state, dtype="<f4").tobytes())
    h.update(np.ascontiguousarray(action, dtype="<f4").tobytes())
    return h.hexdigest()


def write_replay_buffer(
    path: str | Path,
    data: dict[str, np.ndarray],
    episode_ends: np.ndarray,
    attrs: dict | None = None,
    chunk_steps: int = 161,
) -> Path:
    """Write a replay buffer `path` (a `.zarr` folder): `data/<key>` for each array,
    `meta/episode_ends`, and `attrs` (JSON: provenance) on the root group.

    Written into a temp folder beside `path`, read back and checked, then renamed
    into place; an existing `path` is replaced only once the new one is complete,
    and only when it is a replay buffer (anything else there is refused).
    """
    import numcodecs
    import zarr

    path = Path(path)
    if (path.exists() or path.is_symlink()) and not is_dp_zarr(path):
        # the folder is replaced whole: only a replay buffer may be (a folder holding
        # the user's files, or their input data, would be deleted)
        if not path.is_dir() or any(path.iterdir()):
            raise ValueError(f"{path}: exists and is not a replay buffer (it would be "
                             "replaced whole); choose a new path")  # fmt: skip
    ends = np.asarray(episode_ends, dtype=np.int64)
    if ends.ndim != 1 or ends.size == 0 or np.any(np.diff(np.r_[0, ends]) <= 0):
        raise ReplayBufferError(f"{path}: episode_ends must be increasing positive ends")
    for key, arr in data.items():
        if len(arr) != ends[-1]:
            raise ReplayBufferError(
                f"{path}: data/{key} has {len(arr)} steps, episode_ends says {int(ends[-1])}"
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        staged = work / path.name
        root = zarr.open_group(str(staged), mode="w", zarr_format=2)
        codec = numcodecs.Blosc(cname="zstd", clevel=5, shuffle=numcodecs.Blosc.BITSHUFFLE)
        # every chunk written, even all-zero ones: the reader treats a missing chunk
        # as a truncated copy
        config = {"write_empty_chunks": True}
        group = root.require_group("data")
        for key, arr in data.items():
            arr = np.ascontiguousarray(arr)
            group.create_array(
                key, data=arr, chunks=(chunk_steps, *arr.shape[1:]), compressors=codec,
                config=config,
            )  # fmt: skip
        root.require_group("meta").create_array(
            "episode_ends", data=ends, chunks=(max(ends.size, 1),), compressors=codec,
            config=config,
        )  # fmt: skip
        if attrs:
            root.attrs.update(attrs)
        read_replay_buffer(staged, keys=tuple(data))  # complete and consistent
        replace_folder(staged, path, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return path


def replay_buffer_attrs(path: str | Path) -> dict:
    """The root group's attributes (gpi writes its provenance there)."""
    path = Path(path)
    return dict(_open_group(path).attrs)


# -- the "dp-zarr" reader of load_demos ------------------------------------------------
def is_dp_zarr(p: Path) -> bool:
    """A replay buffer: a folder with meta/episode_ends and data/, or a zip holding it."""
    if p.is_dir():  # meta/ and data/ alone would match a LeRobot folder too
        return (p / "meta" / "episode_ends").exists() and (p / "data").is_dir()
    if p.is_file() and zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            return any(n.startswith("meta/episode_ends") for n in z.namelist())
    return False


@reads_data("dp-zarr")
def read_dp_zarr(
    p: Path, obs_key: str = "state", action_key: str = "action", extra_keys=(), state_keys=None
) -> DemoSet:
    """A replay buffer as a `DemoSet`: observations `data/<obs_key>` (or the `state_keys`
    concatenated in order), actions `data/<action_key>`, `extra_keys` as extras."""
    state_keys = list(state_keys or [obs_key])
    keys = (*state_keys, action_key, *extra_keys)
    buf = read_replay_buffer(p, keys=tuple(dict.fromkeys(keys)))
    ends = buf.episode_ends
    obs_key = "+".join(state_keys)
    if len(state_keys) > 1:  # several: concatenated (one key is used as stored, no copy)
        buf.data[obs_key] = np.concatenate(
            [buf.data[k].reshape(len(buf.data[k]), -1) for k in state_keys], 1
        )
    # the one array check (gpi.demos.real_array): complex, text and inexact integers
    # are refused here, not cast
    states = step_array(buf.data[obs_key], f"{p}: data/{obs_key}")
    actions = step_array(buf.data[action_key], f"{p}: data/{action_key}")
    return DemoSet(
        observations=split_episodes(states, ends),
        actions=split_episodes(actions, ends),
        format="dp-zarr",
        path=str(p),
        extras={k: split_episodes(buf.data[k], ends) for k in extra_keys},
        # the root group's attributes: provenance of generated files (gpi data generate)
        info={**replay_buffer_attrs(p), "obs_key": obs_key, "state_keys": [obs_key],
              "action_key": action_key},
    )
