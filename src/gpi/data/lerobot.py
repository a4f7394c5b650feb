"""LeRobot datasets: read v3.0 and v2.1 (v2.0) folders, write v3.0.

A LeRobot dataset is a folder:

* `meta/info.json`: `codebase_version`, `fps`, `features` (dtype, shape, names per key),
  `data_path` / `video_path` templates, `chunks_size`;
* v3.0: `data/chunk-*/file-*.parquet` holds several episodes per file, one row per
  frame (the `index` column counts frames over the whole dataset);
  `meta/episodes/chunk-*/file-*.parquet` gives each episode's rows
  (`dataset_from_index` .. `dataset_to_index`, end excluded), its data file
  (`data/chunk_index`, `data/file_index`) and, per video key, its video file and
  its span in it (`videos/<key>/from_timestamp` .. `to_timestamp`);
* v2.1 / v2.0: one parquet per episode at `data_path`, `meta/episodes.jsonl`
  (`episode_index`, `tasks`, `length`), one mp4 per episode and video key;
* videos (`dtype: video`) are mp4 files, usually AV1 on the hub; a frame is found
  by its timestamp (the episode's `timestamp` column, plus the episode's
  `from_timestamp` in v3.0).

Read with pyarrow; frames decoded with PyAV. Observations are the named state keys
concatenated in order; `info["feature_names"]` keeps info.json's names of each so
that a metric can name its terms.
"""

from __future__ import annotations

import functools
import io
import json
import os
import shutil
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np

from gpi.data.types import DataError, DemoSet, reads_data, step_array
from gpi.io import folder_mode

__all__ = ["is_lerobot", "read_lerobot", "write_lerobot", "feature_names"]

VERSIONS = ("v2.0", "v2.1", "v3.0")
# the per-frame bookkeeping columns every LeRobot dataset has
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def is_lerobot(p: Path) -> bool:
    return p.is_dir() and (p / "meta" / "info.json").is_file()


def _pa():
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError(
            "LeRobot datasets need pyarrow: pip install 'gpi-imitation[formats]'"
        ) from None
    return pq


def _read_table(path: Path, columns=None):
    pq = _pa()
    import pyarrow as pa

    if not path.is_file():
        raise ValueError(f"{path}: missing (the dataset's metadata names it)")
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowInvalid, OSError) as exc:
        raise ValueError(
            f"{path}: not a readable parquet file (truncated or corrupt?): {exc}"
        ) from None


def _column(table, name: str, path: Path) -> np.ndarray:
    """A column as a numpy array: scalars (N,), fixed or variable lists (N, n)."""
    import pyarrow as pa

    col = table.column(name).combine_chunks()
    if (
        pa.types.is_list(col.type)
        or pa.types.is_fixed_size_list(col.type)
        or pa.types.is_large_list(col.type)
    ):
        if col.null_count:
            raise ValueError(f"{path}: column {name!r} has {col.null_count} missing rows")
        flat = col.flatten().to_numpy(zero_copy_only=False)
        n = len(col)
        if n == 0:
            return flat.reshape(0, 0)
        if flat.size % n:
            raise ValueError(f"{path}: column {name!r} has rows of different lengths")
        return flat.reshape(n, flat.size // n)
    return col.to_numpy(zero_copy_only=False)


def feature_names(feature: dict) -> list[str] | None:
    """info.json's `names` of a feature as a flat list (LeRobot writes a list, a dict
    such as {"motors": [...]}, or null)."""
    names = feature.get("names")
    if names is None:
        return None
    if isinstance(names, dict):
        flat = [str(n) for v in names.values() for n in (v if isinstance(v, list) else [v])]
        return flat or None
    return [str(n) for n in names]


def _info(p: Path) -> dict:
    try:
        info = json.loads((p / "meta" / "info.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}/meta/info.json: not readable JSON ({exc})") from None
    if not isinstance(info, dict):
        raise DataError(f"{p}/meta/info.json: a JSON {type(info).__name__}, not an object")
    version = info.get("codebase_version")
    if version not in VERSIONS:
        raise ValueError(f"{p}: LeRobot codebase_version {version!r}; this reader knows {VERSIONS}")
    if not isinstance(info.get("features"), dict):
        raise ValueError(f"{p}/meta/info.json: no 'features'")
    return info


def _episodes_v3(p: Path, info: dict) -> list[dict]:
    files = sorted((p / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise ValueError(f"{p}: no meta/episodes/chunk-*/file-*.parquet (a v3.0 dataset has them)")
    rows: list[dict] = []
    for f in files:
        t = _read_table(f)
        names = [n for n in t.column_names if not n.startswith("stats/")]
        missing = [k for k in _V3_EPISODE_KEYS if k not in names]
        if missing:
            raise DataError(f"{f}: no column(s) {missing} (a v3.0 episodes file has them)")
        rows += t.select(names).to_pylist()
    return _checked_episodes(p, info, rows, "meta/episodes")


def _episodes_v2(p: Path, info: dict) -> list[dict]:
    f = p / "meta" / "episodes.jsonl"
    if not f.is_file():
        raise ValueError(f"{p}: no meta/episodes.jsonl (a v2.x dataset has it)")
    rows = []
    for i, line in enumerate(f.read_text().splitlines()):
        if line.strip():
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{f}: line {i + 1}: not JSON ({exc})") from None
            if not isinstance(row, dict) or "episode_index" not in row:
                raise DataError(f"{f}: line {i + 1}: not an object with an episode_index")
            rows.append(row)
    return _checked_episodes(p, info, rows, "meta/episodes.jsonl")


# what a v3.0 meta/episodes row needs to find its rows
_V3_EPISODE_KEYS = ("episode_index", "data/chunk_index", "data/file_index",
                    "dataset_from_index", "dataset_to_index")  # fmt: skip


def _checked_episodes(p: Path, info: dict, rows: list[dict], where: str) -> list[dict]:
    """The episode rows in index order, each index once, as many as info.json's
    `total_episodes` and, where rows give lengths, frames adding up to `total_frames`
    (a lost meta/episodes file or a cut episodes.jsonl read fewer episodes silently)."""
    try:
        index = [int(r["episode_index"]) for r in rows]
    except (TypeError, ValueError) as exc:
        raise DataError(f"{p}/{where}: an episode_index that is not an integer ({exc})") from None
    seen, twice = set(), set()
    for e in index:
        (twice if e in seen else seen).add(e)
    if twice:
        raise DataError(f"{p}/{where}: episode(s) {sorted(twice)[:5]} listed more than once")
    total = info.get("total_episodes")
    if total is not None and int(total) != len(rows):
        raise DataError(f"{p}: meta/info.json says {int(total)} episodes, {where} lists "
                        f"{len(rows)}")  # fmt: skip
    frames = info.get("total_frames")
    lengths = [r.get("length") for r in rows]
    if frames is not None and None not in lengths and int(frames) != sum(map(int, lengths)):
        raise DataError(f"{p}: meta/info.json says {int(frames)} frames, the episodes in "
                        f"{where} hold {sum(map(int, lengths))}")  # fmt: skip
    return sorted(rows, key=lambda r: int(r["episode_index"]))


@reads_data("lerobot")
def read_lerobot(
    path: str | Path,
    state_keys=("observation.state",),
    action_key: str = "action",
    image_keys=(),
    episodes=None,
):
    """A LeRobot dataset folder as a `DemoSet`: observations = the `state_keys`
    concatenated, actions = `action_key`; `image_keys` (video or image features) as
    extras, (T, H, W, C) uint8 per episode; `episodes`: which episode indices (default
    all)."""
    p = Path(path)
    info = _info(p)
    feats = info["features"]
    state_keys = [state_keys] if isinstance(state_keys, str) else list(state_keys)
    _check_keys(p, feats, state_keys, action_key, image_keys)
    columns = [*dict.fromkeys([*state_keys, action_key]), "episode_index", "timestamp"]
    columns += ["frame_index"] if "frame_index" in feats else []
    columns += [k for k in image_keys if feats[k]["dtype"] == "image"]
    eps, obs, act, stamps = [], [], [], []
    extras: dict[str, list] = {k: [] for k in image_keys}
    for r, f, t, video in _LAYOUTS[info["codebase_version"]](p, info, columns, episodes):
        e = int(r["episode_index"])
        _check_episode(f, t, r, e)
        parts = [_shaped(_column(t, k, f), feats[k], f, e, k) for k in state_keys]
        obs.append(np.concatenate(parts, axis=1).astype(np.float64))
        act.append(_shaped(_column(t, action_key, f), feats[action_key], f, e, action_key)
                   .astype(np.float64))  # fmt: skip
        ts = step_array(_column(t, "timestamp", f), f"{f}: episode {e}: column 'timestamp'")
        stamps.append(ts)
        if ts.size > 1 and np.any(np.diff(ts.reshape(-1)) <= 0):  # they pick video frames
            bad = int(np.argmax(np.diff(ts.reshape(-1)) <= 0)) + 1
            raise DataError(f"{f}: episode {e}: timestamp does not increase at row {bad} "
                            "(rows out of order?)")  # fmt: skip
        if "frame_index" in feats:  # rows out of order would be a demo run backwards
            fi = step_array(_column(t, "frame_index", f), f"{f}: episode {e}: frame_index")
            if not np.array_equal(fi.reshape(-1), np.arange(len(ts))):
                bad = int(np.argmax(fi.reshape(-1) != np.arange(len(ts))))
                raise DataError(f"{f}: episode {e}: frame_index is not 0..{len(ts) - 1} in "
                                f"row order (row {bad} holds {fi.reshape(-1)[bad]:g})")  # fmt: skip
        for k in image_keys:
            if feats[k]["dtype"] == "image":
                extras[k].append(_decode_images(t.column(k).to_pylist(), f, k))
            else:
                vf, offset = video(k)
                fps = float(info.get("fps") or 0) or None
                extras[k].append(decode_video_at(vf, offset + ts, fps, what=f"episode {e}"))
        eps.append(r)
    dims = {k: _dim(feats[k]) for k in state_keys}
    offsets = np.cumsum([0, *dims.values()])
    return DemoSet(
        observations=obs,
        actions=act,
        format="lerobot",
        path=str(p),
        extras=extras,
        info={
            "codebase_version": info["codebase_version"],
            "fps": info.get("fps"),
            "robot_type": info.get("robot_type"),
            "state_keys": state_keys,
            "action_key": action_key,
            "state_slices": {k: (int(a), int(b)) for k, a, b in zip(dims, offsets, offsets[1:])},
            "feature_names": {k: feature_names(feats[k]) for k in [*state_keys, action_key]},
            "episode_index": [int(r["episode_index"]) for r in eps],
            "tasks": [r.get("tasks") for r in eps],
            "timestamps": stamps,
        },
    )


def _check_keys(p: Path, feats: dict, state_keys: list, action_key: str, image_keys) -> None:
    """The keys are features of the dataset, images for image_keys, vectors otherwise."""
    for key in [*state_keys, action_key, *image_keys]:
        if key not in feats:
            raise ValueError(f"{p}: no feature {key!r}; it has {sorted(feats)}")
    for key in image_keys:
        if feats[key].get("dtype") not in ("video", "image"):
            raise ValueError(f"{p}: feature {key!r} is {feats[key].get('dtype')}, not an image")
    for key in [*state_keys, action_key]:
        if feats[key].get("dtype") in ("video", "image", "string"):
            raise ValueError(f"{p}: feature {key!r} is {feats[key]['dtype']}, not a vector")


def _select(p: Path, eps: list[dict], episodes) -> list[dict]:
    """The metadata rows of the `episodes` indices (None: all)."""
    if episodes is None:
        return eps
    want = {int(e) for e in episodes}
    missing = want - {int(r["episode_index"]) for r in eps}
    if missing:
        raise ValueError(f"{p}: no episode(s) {sorted(missing)[:5]}")
    return [r for r in eps if int(r["episode_index"]) in want]


def _data_table(tables: dict, f: Path, columns: list[str]):
    """The data file `f`, read once while its episodes are read (they are stored in
    order: one file is kept at a time), with the `columns` checked."""
    if f not in tables:
        tables.clear()
        tables[f] = _read_table(f)
        missing = [c for c in columns if c not in tables[f].column_names]
        if missing:
            raise ValueError(f"{f}: no column(s) {missing}; it has {tables[f].column_names}")
    return tables[f]


def _read_v3(p: Path, info: dict, columns: list[str], episodes):
    """v3.0: per episode (meta/episodes/*.parquet), its metadata row, its data file, its
    rows of that file (by the `index` column) and where its videos are: (video file,
    the episode's start in it) per video key."""
    tables: dict[Path, object] = {}
    for r in _select(p, _episodes_v3(p, info), episodes):
        e = int(r["episode_index"])
        f = _template(p, info, "data_path", chunk_index=int(r["data/chunk_index"]),
                      file_index=int(r["data/file_index"]))  # fmt: skip
        t = _data_table(tables, f, [*columns, "index"])
        start, stop = int(r["dataset_from_index"]), int(r["dataset_to_index"])
        index = _column(t, "index", f)
        rows = np.flatnonzero((index >= start) & (index < stop))
        if rows.size != stop - start or np.any(np.diff(index[rows]) != 1):
            raise ValueError(
                f"{f}: episode {e}: rows {start}..{stop} expected by meta/episodes, "
                f"{rows.size} found"
            )
        yield r, f, t.take(rows), functools.partial(_video_v3, p, info, r)


def _video_v3(p: Path, info: dict, r: dict, key: str) -> tuple[Path, float]:
    f = _template(p, info, "video_path", video_key=key,
                  chunk_index=int(r[f"videos/{key}/chunk_index"]),
                  file_index=int(r[f"videos/{key}/file_index"]))  # fmt: skip
    return f, float(r[f"videos/{key}/from_timestamp"])


def _read_v2(p: Path, info: dict, columns: list[str], episodes):
    """v2.1 / v2.0: per episode (meta/episodes.jsonl), its metadata row, its own data
    file, and where its videos are (one file per episode and key, from t = 0)."""
    tables: dict[Path, object] = {}
    for r in _select(p, _episodes_v2(p, info), episodes):
        e = int(r["episode_index"])
        chunk = e // int(info.get("chunks_size", 1000))
        f = _template(p, info, "data_path", episode_chunk=chunk, episode_index=e)
        yield r, f, _data_table(tables, f, columns), functools.partial(_video_v2, p, info, e)


def _video_v2(p: Path, info: dict, e: int, key: str) -> tuple[Path, float]:
    chunk = e // int(info.get("chunks_size", 1000))
    f = _template(p, info, "video_path", episode_chunk=chunk, video_key=key, episode_index=e)
    return f, 0.0


def _template(p: Path, info: dict, name: str, **fields) -> Path:
    """A file of the dataset from info.json's path template `name`."""
    template = info.get(name)
    if not isinstance(template, str):
        raise DataError(f"{p}/meta/info.json: no {name} template")
    try:
        return p / template.format(**fields)
    except (KeyError, IndexError, ValueError) as exc:
        raise DataError(f"{p}/meta/info.json: {name} {template!r} has a field this layout "
                        f"does not give ({type(exc).__name__}: {exc}; it gives {sorted(fields)})"
                        ) from None  # fmt: skip


# codebase_version → the reader of its layout
_LAYOUTS = {"v3.0": _read_v3, "v2.1": _read_v2, "v2.0": _read_v2}


def _check_episode(f: Path, t, r: dict, e: int) -> None:
    """The episode's rows carry its index, as many as its metadata says, at least one."""
    ep_col = _column(t, "episode_index", f)
    if np.any(ep_col != e):
        bad = sorted(set(ep_col[ep_col != e].tolist()))[:3]
        raise ValueError(f"{f}: episode {e}: rows carry episode_index {bad}")
    length = r.get("length")
    if length is not None and int(length) != t.num_rows:
        raise ValueError(f"{f}: episode {e}: {t.num_rows} rows, meta says length {length}")
    if t.num_rows == 0:
        raise ValueError(f"{f}: episode {e} has no rows")


def _shaped(col: np.ndarray, feature: dict, f: Path, e: int, key: str) -> np.ndarray:
    """A vector column (T, d) of numbers, d the size info.json's `shape` gives it."""
    x = _as_2d(step_array(col, f"{f}: episode {e}: column {key!r}"))
    if x.shape[1] != _dim(feature):
        shape = feature.get("shape")
        raise DataError(f"{f}: episode {e}: {key} has {x.shape[1]} values a row, "
                        f"meta/info.json's shape {shape} says {_dim(feature)}")  # fmt: skip
    return x


def _dim(feature: dict) -> int:
    return int(np.prod(feature.get("shape") or [1]))


def _as_2d(a: np.ndarray) -> np.ndarray:
    return a[:, None] if a.ndim == 1 else a


# -- frames ------------------------------------------------------------------------------
def _decode_images(values: list, f: Path, key: str) -> np.ndarray:
    """LeRobot's `image` features: a struct {bytes, path} per row (PNG)."""
    from PIL import Image

    out = []
    for v in values:
        data = v.get("bytes") if isinstance(v, dict) else None
        if data is None and isinstance(v, dict) and v.get("path"):
            data = (f.parent / v["path"]).read_bytes()
        if data is None:
            raise ValueError(f"{f}: {key}: a row holds no image bytes")
        out.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
    return np.stack(out)


def decode_video_at(f: Path, stamps: np.ndarray, fps: float | None, what: str = "") -> np.ndarray:
    """Frames (T, H, W, 3) uint8 of mp4 `f` at the timestamps (s): each the frame whose
    presentation time is nearest, within half a frame period."""
    try:
        import av
    except ImportError:
        raise ValueError("LeRobot videos need PyAV: pip install av") from None
    if not f.is_file():
        raise ValueError(f"{f}: missing (the dataset's metadata names it)")
    tol = 0.5 / fps if fps else 1e-3
    want = np.asarray(stamps, np.float64)
    lo, hi = float(want.min()) - tol, float(want.max()) + tol
    times, images, codec = [], [], "unknown"
    try:
        with av.open(str(f)) as container:
            stream = container.streams.video[0]
            codec = stream.codec_context.name
            if lo > 1.0:  # several episodes per file (v3.0): start near this one
                container.seek(int((lo - 1.0) / stream.time_base), stream=stream)
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base)
                if t > hi:
                    break
                if t >= lo:
                    times.append(t)
                    images.append(frame.to_ndarray(format="rgb24"))
    except av.error.FFmpegError as exc:
        raise ValueError(
            f"{f}: could not decode the video (codec {codec}): {exc}; PyAV here decodes "
            f"{sorted(c for c in av.codecs_available if c in ('av1', 'libdav1d', 'h264', 'hevc'))}"
        ) from None
    t = np.asarray(times)
    if t.size == 0:
        raise ValueError(
            f"{f}: {what}: no frames between {lo:.3f} and {hi:.3f} s: shorter than its episode?"
        )
    j = np.searchsorted(t, want)
    left, right = np.clip(j - 1, 0, t.size - 1), np.clip(j, 0, t.size - 1)
    j = np.where(np.abs(t[left] - want) <= np.abs(t[right] - want), left, right)
    bad = np.flatnonzero(np.abs(t[j] - want) > tol)
    if bad.size:
        raise ValueError(
            f"{f}: {what}: no frame at {want[bad[0]]:.3f} s ({bad.size} of {want.size} "
            f"timestamps missing; decoded frames span {t[0]:.3f}..{t[-1]:.3f} s): "
            "shorter than its episode?"
        )
    return np.stack([images[i] for i in j])


# -- writing v3.0 ------------------------------------------------------------------------
def _fixed_list(a: np.ndarray, dtype: str = "float32"):
    import pyarrow as pa

    if dtype not in ("float32", "float64"):
        raise ValueError(f"features: a vector feature is float32 or float64, got {dtype!r}")
    a = np.ascontiguousarray(a, dtype=dtype)
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])


_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def _stats(a: np.ndarray) -> dict:
    """LeRobot's per-feature statistics: min, max, mean, std, count and the quantiles
    q01 … q99; vectors per coordinate, images per channel in [0, 1] with shape (C, 1, 1)."""
    a = np.asarray(a, np.float64)
    n = int(a.shape[0])
    if a.ndim == 4:  # (N, H, W, C) frames
        a = (a / 255.0).transpose(0, 3, 1, 2).reshape(a.shape[0], a.shape[3], -1)
        a = a.transpose(0, 2, 1).reshape(-1, a.shape[1])  # pixels × channels
        shape = lambda v: v[:, None, None]  # noqa: E731
    else:
        shape = lambda v: v  # noqa: E731
    out = {"min": a.min(0), "max": a.max(0), "mean": a.mean(0), "std": a.std(0)}
    out = {k: shape(v).tolist() for k, v in out.items()}
    out["count"] = [n]
    for q in _QUANTILES:
        out[f"q{round(q * 100):02d}"] = shape(np.quantile(a, q, axis=0)).tolist()
    return out


# tasks.parquet as pandas writes it (LeRobot reads it with pandas: the task is the index)
_TASKS_PANDAS = {
    "index_columns": ["__index_level_0__"],
    "column_indexes": [
        {
            "name": None,
            "field_name": None,
            "pandas_type": "unicode",
            "numpy_type": "str",
            "metadata": {"encoding": "UTF-8"},
        }
    ],
    "columns": [
        {
            "name": "task_index",
            "field_name": "task_index",
            "pandas_type": "int64",
            "numpy_type": "int64",
            "metadata": None,
        },
        {
            "name": None,
            "field_name": "__index_level_0__",
            "pandas_type": "unicode",
            "numpy_type": "object",
            "metadata": None,
        },
    ],
    "attributes": {},
    "creator": {"library": "pyarrow"},
    "pandas_version": "2.2.0",
}


def write_lerobot(
    dest: str | Path,
    episodes: list[dict[str, np.ndarray]],
    features: dict[str, dict],
    fps: int,
    task: str = "",
    robot_type: str | None = None,
    video_codec: str = "libsvtav1",
) -> Path:
    """Write a LeRobot v3.0 dataset (one data file, one video file per key) to `dest`,
    which must not exist; written to a temporary folder beside it, then renamed.

    episodes: per episode, {feature key: (T, …) array}; features: key → {"dtype":
    "float32" | "float64" | "video", "shape": [...], "names": [...] or None}."""
    import pyarrow.parquet  # noqa: F401  (the writers need it: fail before writing)

    dest = Path(dest)
    if dest.exists():
        raise ValueError(f"{dest}: exists; choose a new folder")
    if not episodes:
        raise ValueError("write_lerobot: no episodes")
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]
    vector_keys = [k for k, f in features.items() if f["dtype"] != "video"]
    lengths = _episode_lengths(episodes, features)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        all_feats = _info_features(features)
        dtypes = {k: features[k]["dtype"] for k in vector_keys}
        _write_data(tmp, episodes, vector_keys, lengths, fps, dtypes)
        for k in video_keys:
            all_feats[k]["info"] = _write_video(tmp, k, episodes, fps, video_codec)
        _write_meta(tmp, episodes, features, all_feats, video_keys, lengths, fps, task, robot_type)
        folder_mode(tmp)
        os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _episode_lengths(episodes: list[dict], features: dict) -> list[int]:
    """Each episode's length: every feature present, all of one length."""
    lengths = []
    for i, ep in enumerate(episodes):
        ns = {k: len(ep[k]) for k in features if k in ep}
        missing = [k for k in features if k not in ep]
        if missing or len(set(ns.values())) != 1:
            raise ValueError(f"episode {i}: lengths {ns}, missing {missing}")
        lengths.append(next(iter(ns.values())))
    return lengths


def _bookkeeping(lengths: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of the whole dataset: its index in its episode, its episode's index."""
    frame = np.concatenate([np.arange(n) for n in lengths])
    return frame, np.repeat(np.arange(len(lengths)), lengths)


def _info_features(features: dict) -> dict:
    """info.json's `features`: the dataset's, then the bookkeeping columns."""
    return {
        **{
            k: {"dtype": f["dtype"], "shape": list(f["shape"]), "names": f.get("names")}
            for k, f in features.items()
        },
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _write_data(
    tmp: Path, episodes: list[dict], vector_keys: list[str], lengths, fps: int, dtypes=None
):
    """data/chunk-000/file-000.parquet: the `vector_keys` features and the bookkeeping
    columns, one row per frame."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    dtypes = dtypes or {}
    N = int(np.sum(lengths))
    frame, ep_idx = _bookkeeping(lengths)
    cols = {
        k: _fixed_list(
            np.concatenate([_as_2d(np.asarray(ep[k])) for ep in episodes]),
            dtypes.get(k, "float32"),
        )
        for k in vector_keys
    }
    cols["timestamp"] = pa.array((frame / fps).astype(np.float32))
    cols["frame_index"] = pa.array(frame.astype(np.int64))
    cols["episode_index"] = pa.array(ep_idx.astype(np.int64))
    cols["index"] = pa.array(np.arange(N, dtype=np.int64))
    cols["task_index"] = pa.array(np.zeros(N, np.int64))
    (tmp / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(cols), tmp / "data" / "chunk-000" / "file-000.parquet")


def _write_video(tmp: Path, key: str, episodes: list[dict], fps: int, codec: str) -> dict:
    """videos/<key>/chunk-000/file-000.mp4: every episode's frames, one after the other;
    returns the feature's `info` for info.json."""
    (tmp / "videos" / key / "chunk-000").mkdir(parents=True)
    frames = np.concatenate([np.asarray(ep[key], np.uint8) for ep in episodes])
    encode_video(tmp / "videos" / key / "chunk-000" / "file-000.mp4", frames, fps, codec)
    return {
        "video.height": int(frames.shape[1]),
        "video.width": int(frames.shape[2]),
        "video.codec": "av1" if "av1" in codec else codec,
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": int(frames.shape[3]),
        "has_audio": False,
    }


def _write_meta(
    tmp: Path,
    episodes: list[dict],
    features: dict,
    all_feats: dict,
    video_keys: list[str],
    lengths: list[int],
    fps: int,
    task: str,
    robot_type: str | None,
) -> None:
    """meta/: episodes/chunk-000/file-000.parquet (each episode's rows, video spans and
    statistics), tasks.parquet, info.json (features: `all_feats`) and stats.json."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ends = np.cumsum(lengths)
    starts = ends - np.asarray(lengths)
    N = int(ends[-1])
    ep_rows = {
        "episode_index": list(range(len(episodes))),
        "tasks": [[task]] * len(episodes),
        "length": [int(n) for n in lengths],
        "data/chunk_index": [0] * len(episodes),
        "data/file_index": [0] * len(episodes),
        "dataset_from_index": starts.tolist(),
        "dataset_to_index": ends.tolist(),
    }
    for k in video_keys:
        ep_rows[f"videos/{k}/chunk_index"] = [0] * len(episodes)
        ep_rows[f"videos/{k}/file_index"] = [0] * len(episodes)
        ep_rows[f"videos/{k}/from_timestamp"] = (starts / fps).tolist()
        ep_rows[f"videos/{k}/to_timestamp"] = (ends / fps).tolist()
    ep_rows["meta/episodes/chunk_index"] = [0] * len(episodes)
    ep_rows["meta/episodes/file_index"] = [0] * len(episodes)
    frame, ep_idx = _bookkeeping(lengths)
    per_frame = {
        **{k: [_as_2d(np.asarray(ep[k])) for ep in episodes] for k in features},
        "timestamp": np.split(frame[:, None] / fps, ends[:-1]),
        "frame_index": np.split(frame[:, None], ends[:-1]),
        "episode_index": np.split(ep_idx[:, None], ends[:-1]),
        "index": np.split(np.arange(N)[:, None], ends[:-1]),
        "task_index": np.split(np.zeros((N, 1)), ends[:-1]),
    }
    for k in video_keys:
        per_frame[k] = [np.asarray(ep[k]) for ep in episodes]
    for k, parts in per_frame.items():
        per_ep = [_stats(x) for x in parts]
        for stat in per_ep[0]:
            ep_rows[f"stats/{k}/{stat}"] = [s_[stat] for s_ in per_ep]
    stats = {k: _stats(np.concatenate(parts)) for k, parts in per_frame.items()}
    (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(ep_rows), tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    tasks = pa.table(
        {
            "task_index": pa.array([0], pa.int64()),
            "__index_level_0__": pa.array([task], pa.string()),
        }
    )
    tasks = tasks.replace_schema_metadata({"pandas": json.dumps(_TASKS_PANDAS)})
    pq.write_table(tasks, tmp / "meta" / "tasks.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": N,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": int(fps),
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        if video_keys
        else None,
        "features": all_feats,
    }
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))


def encode_video(path: Path, frames: np.ndarray, fps: int, codec: str = "libsvtav1") -> None:
    """(T, H, W, 3) uint8 frames to an mp4, one frame per 1/fps s from t = 0."""
    import av

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole config at "info"
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=int(fps))
        stream.width, stream.height = int(frames.shape[2]), int(frames.shape[1])
        stream.pix_fmt = "yuv420p"
        stream.time_base = Fraction(1, int(fps))
        if codec == "libsvtav1":
            stream.options = {"preset": "12", "crf": "30", "g": "2"}
        for i, img in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            vf.pts = i
            for packet in stream.encode(vf):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
