"""robomimic's HDF5 demonstrations: the layout, a writer, the reader, the download.

Layout (robomimic's own): group `data` with attributes `total` (samples in
all demos) and `env_args` (JSON: `env_name`, `type`, `env_kwargs` with the
robosuite controller config, `env_version`); per demo `data/demo_<i>` with
attributes `num_samples` and `model_file` (the MJCF that robomimic's
`reset_to` needs) and datasets `actions`, `states`, `rewards`, `dones`,
`obs/<key>`, `next_obs/<key>`; `mask/<filter>` (e.g. `train`, `valid`): the
names of the demos in each split. One reader serves robomimic's files and the
ones gpi writes; it registers with `gpi.data.load_demos` as "robomimic".

Downloads take robomimic's v1.5 `low_dim` files (recorded for robosuite 1.5):
files whose `env_version` is 1.4.x (robomimic v0.3's, robosuite 1.4.1
controller settings) are refused by `verify_robomimic`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from gpi.data.fetch import fetch_url
from gpi.data.paths import default_data_dir
from gpi.data.types import DataError, DemoSet, reads_data, step_array
from gpi.io import atomic_path

__all__ = [
    "ROBOMIMIC_TASKS",
    "ROBOMIMIC_KINDS",
    "DEFAULT_OBS_KEYS",
    "RobomimicError",
    "robomimic_url",
    "write_robomimic",
    "is_robomimic",
    "read_robomimic",
    "verify_robomimic",
    "download_robomimic",
]

ROBOMIMIC_TASKS = ("lift", "can", "square")
ROBOMIMIC_KINDS = ("ph", "mh")
# robot part, then the object state (the environment terms)
DEFAULT_OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
_URL = (
    "https://huggingface.co/datasets/amandlek/robomimic/resolve/main/"
    "v1.5/{task}/{kind}/low_dim_v15.hdf5"
)


class RobomimicError(DataError):
    """The file is not a usable robomimic dataset; the message says what is wrong."""


def robomimic_url(task: str, kind: str) -> str:
    """robomimic's published v1.5 low-dim file for a task and a demonstrator kind."""
    if task not in ROBOMIMIC_TASKS:
        raise ValueError(f"task: expected one of {ROBOMIMIC_TASKS}, got {task!r}")
    if kind not in ROBOMIMIC_KINDS:
        raise ValueError(f"kind: expected one of {ROBOMIMIC_KINDS}, got {kind!r}")
    return _URL.format(task=task, kind=kind)


def _demo_names(data) -> list[str]:
    """demo_0, demo_1, … in numeric order (not the file's lexicographic one)."""
    names = [k for k in data.keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(names, key=lambda k: int(k.split("_")[1]))


def write_robomimic(
    path: str | Path,
    episodes: list[dict],
    env_args: dict,
    valid_fraction: float = 0.1,
    seed: int = 0,
    attrs: dict | None = None,
) -> Path:
    """Write episodes in robomimic's layout, atomically (a temp file, then a rename).

    Each episode: {"actions" (T, a), "states" (T, s), "rewards" (T,), "dones"
    (T,), "obs": {key: (T, d)}, "next_obs": {key: (T, d)}, "model_file": str}.
    `mask/train` and `mask/valid` split the episodes (a `valid_fraction` of
    them, drawn from `seed`). `attrs`: more attributes on `data` (JSON-encoded).
    """
    import h5py

    if not episodes:
        raise RobomimicError(f"{path}: no episodes to write")
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            total = 0
            for i, ep in enumerate(episodes):
                T = len(ep["actions"])
                for key in ("states", "rewards", "dones"):
                    if len(ep[key]) != T:
                        raise RobomimicError(
                            f"episode {i}: {key} has {len(ep[key])} rows, {T} actions"
                        )
                for group in ("obs", "next_obs"):
                    for key, v in ep[group].items():
                        if len(v) != T:
                            raise RobomimicError(
                                f"episode {i}: {group}/{key} has {len(v)} rows, {T} actions"
                            )
                g = data.create_group(f"demo_{i}")
                g.attrs["num_samples"] = T
                g.attrs["model_file"] = ep.get("model_file", "")
                for key in ("actions", "states", "rewards", "dones"):
                    g.create_dataset(key, data=np.asarray(ep[key]))
                for group in ("obs", "next_obs"):
                    sub = g.create_group(group)
                    for key, v in ep[group].items():
                        sub.create_dataset(key, data=np.asarray(v))
                total += T
            data.attrs["total"] = total
            data.attrs["env_args"] = json.dumps(env_args)
            for key, value in (attrs or {}).items():
                data.attrs[key] = json.dumps(value)
            names = np.array([f"demo_{i}" for i in range(len(episodes))])
            rng = np.random.default_rng(seed)
            n_valid = int(round(valid_fraction * len(names))) if len(names) > 1 else 0
            valid = set(rng.choice(len(names), n_valid, replace=False).tolist())
            mask = f.create_group("mask")
            for split, pick in (("train", False), ("valid", True)):
                chosen = [n for i, n in enumerate(names) if (i in valid) == pick]
                mask.create_dataset(split, data=np.array(chosen, dtype="S"))
        read_robomimic(tmp, obs_keys=tuple(episodes[0]["obs"]))  # complete and consistent
    return path


def is_robomimic(p: Path) -> bool:
    """An .hdf5 / .h5 file whose `data` group has robomimic's `env_args` attribute."""
    if not (p.is_file() and p.suffix in (".hdf5", ".h5")):
        return False
    try:
        import h5py

        with h5py.File(p, "r") as f:
            return "data" in f and "env_args" in f["data"].attrs
    except (ImportError, OSError):
        return False


@reads_data("robomimic")
def read_robomimic(
    path: str | Path, obs_keys: tuple[str, ...] | None = None, filter_key: str | None = None
):
    """The demos as a `DemoSet`: observations are the `obs_keys` concatenated in order
    (default: eef position, eef quaternion, gripper, object), actions as stored;
    extras `states`, `rewards`, `dones`; info `env_args`, `model_files`, `obs_keys`,
    `obs_dims` (the metric's terms), `demos` (names) and `masks` (filter → names).
    `filter_key`: only the demos of that mask (e.g. "train")."""
    import h5py

    path = Path(path)
    keys = tuple(obs_keys or DEFAULT_OBS_KEYS)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RobomimicError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        if "data" not in f:
            raise RobomimicError(f"{path}: no 'data' group (not a robomimic file)")
        data = f["data"]
        if not isinstance(data, h5py.Group):
            raise RobomimicError(f"{path}: data is a {type(data).__name__}, not a group of demos")
        if "env_args" not in data.attrs:
            raise RobomimicError(f"{path}: data has no env_args attribute")
        try:
            env_args = json.loads(data.attrs["env_args"])
        except (TypeError, ValueError) as exc:
            raise RobomimicError(f"{path}: env_args is not JSON ({exc})") from None
        if not isinstance(env_args, dict):
            raise RobomimicError(
                f"{path}: env_args is a JSON {type(env_args).__name__}, not an object"
            )
        masks = {}
        if "mask" in f:
            for k in f["mask"]:
                masks[k] = [
                    n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][k][()]
                ]
        names = _demo_names(data)
        if filter_key is not None:
            if filter_key not in masks:
                raise RobomimicError(
                    f"{path}: no mask {filter_key!r}; masks: {sorted(masks) or 'none'}"
                )
            wanted = set(masks[filter_key])
            names = [n for n in names if n in wanted]
        if not names:
            raise RobomimicError(f"{path}: no demos (data/demo_<i>)")
        obs, actions, extras = [], [], {"states": [], "rewards": [], "dones": []}
        model_files, dims = [], None
        total = 0
        for name in names:
            g = data[name]
            for need in ("actions", "obs"):
                if need not in g:
                    raise RobomimicError(f"{path}: {name} has no {need}")
            missing = [k for k in keys if k not in g["obs"]]
            if missing:
                raise RobomimicError(
                    f"{path}: {name}/obs has no {missing}; it has {sorted(g['obs'].keys())}"
                )
            A = step_array(g["actions"][()], f"{path}: {name}/actions")
            T = len(A)
            parts = []
            for k in keys:  # each key's own rows: one per action, as robomimic defines
                v = step_array(g["obs"][k][()], f"{path}: {name}/obs/{k}")
                if len(v) != T:
                    raise RobomimicError(
                        f"{path}: {name}/obs/{k} has {len(v)} rows, {name}/actions {T}"
                    )
                parts.append(v.reshape(T, -1))
            if dims is not None and [p.shape[1] for p in parts] != dims:
                got = [p.shape[1] for p in parts]
                raise RobomimicError(
                    f"{path}: {name}/obs {dict(zip(keys, got))} coordinates, "
                    f"{names[0]} has {dict(zip(keys, dims))}"
                )
            dims = dims or [p.shape[1] for p in parts]
            n = int(g.attrs.get("num_samples", T))
            if n != T:
                raise RobomimicError(f"{path}: {name}: num_samples {n}, {T} actions")
            obs.append(np.concatenate(parts, axis=1))
            actions.append(A.reshape(T, -1))
            for k in extras:
                extras[k].append(np.asarray(g[k][()]) if k in g else np.zeros(T))
            model_files.append(str(g.attrs.get("model_file", "")))
            total += T
        if filter_key is None and "total" in data.attrs and int(data.attrs["total"]) != total:
            raise RobomimicError(
                f"{path}: data.total says {int(data.attrs['total'])} samples, "
                f"the demos hold {total}"
            )
        info = {
            "env_args": env_args,
            "env_version": env_args.get("env_version"),
            "obs_keys": list(keys),
            "obs_dims": dims,
            "demos": names,
            "masks": masks,
            "model_files": model_files,
        }
        for key, value in data.attrs.items():
            if key not in ("env_args", "total"):
                try:
                    info[key] = json.loads(value)
                except (TypeError, ValueError):
                    info[key] = value
    return DemoSet(
        observations=obs, actions=actions, format="robomimic", path=str(path), extras=extras,
        info=info,
    )  # fmt: skip


def verify_robomimic(path: str | Path) -> dict:
    """Check a file before it is installed: it reads as robomimic's layout with the
    default observation keys, and was recorded for robosuite 1.5; returns its env_args."""
    demos = read_robomimic(path)
    version = str(demos.info.get("env_version") or "")
    if version.startswith("1.4"):
        raise RobomimicError(
            f"{path}: recorded with robosuite {version} (robomimic v0.3's v1.4.1 files, "
            "robosuite 1.4 controller settings); gpi replays robomimic demos on robosuite "
            "1.5: use the v1.5 files (low_dim_v15.hdf5)"
        )
    if not version.startswith("1.5"):
        raise RobomimicError(f"{path}: env_version {version or 'missing'}; expected 1.5.x")
    return demos.info["env_args"]


def download_robomimic(
    task: str,
    kind: str = "ph",
    dest: str | Path | None = None,
    source: str | None = None,
    quiet: bool = False,
) -> Path:
    """Fetch (or copy `source`, a local file), verify and install robomimic's v1.5
    low-dim file as DEST/robomimic/<task>/<kind>/low_dim_v15.hdf5, atomically: a
    bad download leaves nothing behind and an existing good copy untouched."""
    url = robomimic_url(task, kind)
    root = Path(dest).expanduser() if dest is not None else default_data_dir()
    final = root / "robomimic" / task / kind / "low_dim_v15.hdf5"
    final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".gpi-download-", dir=final.parent))
    try:
        staged = work / final.name
        src = source or url
        if src.startswith(("http://", "https://")):
            hint = "pass --source with a local low_dim_v15.hdf5"
            fetch_url(src, staged, quiet, hint)
        else:
            local = Path(src).expanduser()
            if not local.is_file():
                raise FileNotFoundError(f"{local}: source not found")
            shutil.copyfile(local, staged)
        env_args = verify_robomimic(staged)
        want = {"lift": "Lift", "can": "PickPlaceCan", "square": "NutAssemblySquare"}[task]
        if env_args.get("env_name") != want:
            raise RobomimicError(
                f"{src}: env_name {env_args.get('env_name')!r}, expected {want!r} for {task}"
            )
        os.replace(staged, final)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return final
