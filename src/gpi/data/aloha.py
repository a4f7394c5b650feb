"""ALOHA / ACT episode files: the layout, a writer and the reader.

Layout (ACT's sim and real recordings): one HDF5 file per episode,
`episode_<i>.hdf5`, a dataset being a folder of them; root attribute `sim`
(bool); datasets `/observations/qpos` (T, 14: each arm's 6 joints and its
normalised gripper, left then right), `/observations/qvel` (T, 14),
`/observations/images/<camera>` (T, H, W, 3) uint8, and `/action` (T, 14: joint
position targets and gripper commands). Files gpi writes add
`/observations/env_state` (T, d: the objects' poses, the privileged state a
state policy may use) and root attributes `task` and `seed`; images are stored
gzip-compressed, one chunk per frame.

The reader serves gpi's files and a user's own ALOHA recordings and registers
with `gpi.data.load_demos` as "aloha": options `state_keys` (default
`observations/qpos`; several are concatenated in order), `action_key`
(`action`) and `image_keys` (e.g. `observations/images/top`, loaded as extras).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from gpi.data.types import DataError, DemoSet, damaged, reads_data, step_array
from gpi.io import atomic_path

__all__ = ["aloha_episode_files", "is_aloha", "read_aloha", "write_aloha_episode"]

_EPISODE = re.compile(r"^episode_(\d+)\.hdf5$")


def _h5py():
    try:
        import h5py
    except ImportError as e:  # pragma: no cover - h5py ships with the extras
        raise ImportError("ALOHA files need h5py: pip install 'gpi-imitation[formats]'") from e
    return h5py


def write_aloha_episode(
    path: str | os.PathLike,
    qpos: np.ndarray,
    action: np.ndarray,
    qvel: np.ndarray | None = None,
    images: dict[str, np.ndarray] | None = None,
    env_state: np.ndarray | None = None,
    attrs: dict | None = None,
    sim: bool = True,
) -> Path:
    """Write one episode in the ACT layout, atomically (a temp file, then a rename)."""
    h5py = _h5py()
    qpos, action = np.asarray(qpos, np.float64), np.asarray(action, np.float64)
    T = len(qpos)
    if qpos.ndim != 2 or action.shape != (T, qpos.shape[1]):
        raise ValueError(f"qpos {qpos.shape} and action {action.shape}: expected (T, n) both")
    arrays = {"qvel": qvel, "env_state": env_state}
    for name, a in arrays.items():
        if a is not None and len(a) != T:
            raise ValueError(f"{name}: {len(a)} steps, qpos has {T}")
    for cam, img in (images or {}).items():
        if img.shape[0] != T or img.ndim != 4 or img.shape[-1] != 3 or img.dtype != np.uint8:
            raise ValueError(f"images[{cam!r}]: expected ({T}, H, W, 3) uint8, "
                             f"got {img.shape} {img.dtype}")  # fmt: skip
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["sim"] = bool(sim)
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
        obs = f.create_group("observations")
        obs.create_dataset("qpos", data=qpos)
        for name, a in arrays.items():
            if a is not None:
                obs.create_dataset(name, data=np.asarray(a, np.float64))
        if images:
            grp = obs.create_group("images")
            for cam, img in images.items():
                grp.create_dataset(cam, data=img, chunks=(1, *img.shape[1:]),
                                   compression="gzip", compression_opts=4)  # fmt: skip
        f.create_dataset("action", data=action)
    return path


def aloha_episode_files(path: str | os.PathLike) -> list[Path]:
    """The episode files of a dataset folder (by episode number), or [path] for a file."""
    p = Path(path)
    if p.is_file():
        return [p]
    files = [(int(m.group(1)), q) for q in p.iterdir() if (m := _EPISODE.match(q.name))]
    return [q for _, q in sorted(files)]


def is_aloha(path: str | os.PathLike) -> bool:
    """A folder of episode_<i>.hdf5 files, or one file with /observations/qpos and
    /action."""
    p = Path(path)
    if p.is_dir():
        # a folder of episode_<i>.hdf5 files is one by its names: a damaged first episode
        # is then named by the reader, not taken for "no format"
        return bool(aloha_episode_files(p))
    if not (p.is_file() and p.suffix in (".hdf5", ".h5")):
        return False
    try:
        h5py = _h5py()
        with h5py.File(p, "r") as f:
            return "action" in f and "observations" in f and "qpos" in f["observations"]
    except (ImportError, OSError):
        return False


@reads_data("aloha")
def read_aloha(
    path: str | os.PathLike,
    state_keys=None,
    action_key: str | None = None,
    image_keys=(),
):
    """A `DemoSet` from an ALOHA episode file or a folder of them (module doc)."""
    h5py = _h5py()
    files = aloha_episode_files(path)
    if not files:
        raise ValueError(f"{path}: no episode_<i>.hdf5 files")
    keys = list(state_keys or ("observations/qpos",))
    action_key = action_key or "action"
    obs, acts, extras, info = [], [], {k: [] for k in image_keys}, {"episode": [], "attrs": []}
    for fp in files:
        try:
            o, a, images, attrs = _read_episode(h5py, fp, keys, action_key, image_keys)
        except DataError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever this file makes h5py raise
            raise damaged(fp, "damaged or unreadable ALOHA episode", exc) from None
        if obs and (o.shape[1], a.shape[1]) != (obs[0].shape[1], acts[0].shape[1]):
            first = f"{files[0].name} has {obs[0].shape[1]} and {acts[0].shape[1]}"
            raise DataError(
                f"{fp}: {o.shape[1]} state and {a.shape[1]} action values a step, {first}"
            )
        obs.append(o)
        acts.append(a)
        for k in image_keys:
            extras[k].append(images[k])
        info["episode"].append(fp.name)
        info["attrs"].append(attrs)
    info["state_keys"] = keys
    return DemoSet(observations=obs, actions=acts, format="aloha", path=str(path),
                   extras=extras, info=info)  # fmt: skip


def _read_episode(h5py, fp, keys, action_key, image_keys):
    """One episode file: (states (T, n), actions (T, m), {image key: frames}, attrs),
    every array of one row per step."""
    with h5py.File(fp, "r") as f:
        for k in [*keys, action_key, *image_keys]:
            if k not in f or not hasattr(f[k], "shape"):
                raise DataError(f"{fp}: no dataset {k!r} (has {_names(f)})")
        parts = [step_array(f[k][()], f"{fp}: {k}") for k in keys]
        parts = [p[:, None] if p.ndim == 1 else p.reshape(len(p), -1) for p in parts]
        a = step_array(f[action_key][()], f"{fp}: {action_key}")
        a = a[:, None] if a.ndim == 1 else a
        images = {k: np.asarray(f[k][()]) for k in image_keys}
        for k, v in [*zip(keys, parts), (action_key, a), *images.items()]:
            if len(v) != len(a):
                raise DataError(f"{fp}: {k} has {len(v)} rows, {action_key} {len(a)}")
        attrs = {k: _plain(v) for k, v in f.attrs.items()}
    o = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
    return o, a, images, attrs


def _names(f) -> list[str]:
    out = []
    f.visit(lambda name: out.append(name) if hasattr(f[name], "shape") else None)
    return out


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v
