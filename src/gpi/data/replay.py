"""Reader for Diffusion Policy's replay-buffer format (zarr format 2).

Layout: `data/<key>` arrays of equal length N (state, action, img, ...),
`meta/episode_ends` (E,) exclusive end index of each episode. Both a
directory store (`*.zarr`) and a zip store (`*.zarr.zip`) are read;
`write_replay_buffer` writes a directory store (zarr format 2, Blosc-zstd
as the published file), atomically.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.io import replace_folder

__all__ = [
    "ReplayBuffer",
    "ReplayBufferError",
    "array_sha256",
    "read_replay_buffer",
    "replay_buffer_attrs",
    "write_replay_buffer",
    "lowdim_sha256",
]


class ReplayBufferError(ValueError):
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
    return arr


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
    ends = _read(_array(group, path, key), path, key).astype(np.int64)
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
    into place; an existing `path` is replaced only once the new one is complete.
    """
    import numcodecs
    import zarr

    path = Path(path)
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
