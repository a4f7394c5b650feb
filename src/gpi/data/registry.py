"""One entry for demonstrations: `load_demos(path, format="auto")` and a registry of readers.

A reader turns one file (or folder) into a `DemoSet`: episodes of
observations and actions as the dataset stores them (env actions, in the
env's units; a task adapter turns them into GPI velocities), the per-step
arrays beside them (`extras`: rewards, images, …) and per-episode or per-file
facts (`info`). A new format registers its reader here (`register_reader`)
and every command that takes demos can read it.

Readers here:
* "dp-zarr": Diffusion Policy's replay buffer (`data/<key>`, `meta/episode_ends`),
  a `.zarr` folder or a `.zarr.zip`; options `obs_key` (default "state"),
  `action_key` ("action"), `extra_keys` (e.g. ("img",));
* "episodes-npz": one array per episode and key, `demo{i}/observations`,
  `demo{i}/actions` (and e.g. `demo{i}/rewards`, as extras), as the Adroit human
  demonstrations are stored;
* "robomimic": robomimic's HDF5 (`data/demo_<i>/obs/<key>`, actions, states, masks;
  `gpi.data.robomimic`), options `obs_keys` (concatenated in order) and `filter_key`;
* "aloha": ALOHA / ACT episode files (`episode_<i>.hdf5`: `/observations/qpos`,
  `/observations/images/<cam>`, `/action`; `gpi.data.aloha`), a folder or one file,
  option `image_keys`;
* "lerobot": a LeRobot dataset folder, v3.0 or v2.1 (`gpi.data.lerobot`);
* "minari": a Minari dataset folder (`gpi.data.minari_reader`);
* "gpi-npz": gpi's episode files (`gpi data generate …`, the embedded PushT
  demos): flat arrays with `episode_ends`, observations under "observations",
  "states" or "state", actions under "actions" or "action", other per-step
  arrays as extras and per-episode arrays (length E) in `info`.

Every reader takes the same two options, `state_keys` (one name or several,
concatenated in order) and `action_key`; None keeps the format's own default
("observation.state"/"action" for LeRobot, "state"/"action" for the zarr, the
arm's low-dim keys/"actions" for robomimic, "observation"/"actions" for Minari,
"observations/qpos"/"action" for ALOHA).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["DemoSet", "READERS", "find_reader", "load_demos", "register_reader"]


@dataclass(frozen=True)
class DemoSet:
    """Demonstrations as a file holds them, split into episodes."""

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    format: str
    path: str
    extras: dict[str, list[np.ndarray]] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.observations) != len(self.actions) or not self.observations:
            raise ValueError(
                f"{self.path}: {len(self.observations)} observation and {len(self.actions)} "
                "action episodes (expected the same number, at least one)"
            )
        for i, (o, a) in enumerate(zip(self.observations, self.actions)):
            if len(o) != len(a):
                raise ValueError(
                    f"{self.path}: episode {i}: {len(o)} observations, {len(a)} actions"
                )

    @property
    def n_episodes(self) -> int:
        return len(self.observations)

    @property
    def n_steps(self) -> int:
        return int(sum(len(o) for o in self.observations))


@dataclass(frozen=True)
class Reader:
    name: str
    detect: Callable[[Path], bool]
    read: Callable[..., DemoSet]


READERS: dict[str, Reader] = {}


def register_reader(
    name: str, detect: Callable[[Path], bool], read: Callable[..., DemoSet]
) -> None:
    """Add a format: `detect(path)` says whether a path looks like it (for "auto"),
    `read(path, **options)` returns a DemoSet."""
    READERS[name] = Reader(name, detect, read)


def load_demos(
    path: str | Path,
    format: str = "auto",
    state_keys=None,
    action_key: str | None = None,
    **options,
) -> DemoSet:
    """Read demonstrations from `path` with the reader of `format` ("auto": the first
    registered reader that recognises the path); `state_keys` / `action_key`: which
    arrays are the state (concatenated in order) and the action, None: the format's
    default."""
    p = Path(path).expanduser()
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder")
    reader = find_reader(p, format)
    if state_keys is not None:
        options["state_keys"] = [state_keys] if isinstance(state_keys, str) else list(state_keys)
    if action_key is not None:
        options["action_key"] = action_key
    return reader.read(p, **options)


def find_reader(p: Path, format: str = "auto") -> Reader:
    """The reader for `format`, or for "auto" the first that recognises `p`."""
    if format == "auto":
        found = [r for r in READERS.values() if r.detect(p)]
        if not found:
            raise ValueError(
                f"{p}: no demonstration reader recognises it (a LeRobot folder has "
                "meta/info.json, a zarr meta/episode_ends, a Minari folder "
                f"data/metadata.json); formats: {sorted(READERS)}"
            )
        return found[0]
    if format in READERS:
        return READERS[format]
    raise ValueError(f"format: expected 'auto' or one of {sorted(READERS)}, got {format!r}")


def _split(arr: np.ndarray, ends: np.ndarray) -> list[np.ndarray]:
    return np.split(arr, ends[:-1])


# -- Diffusion Policy's replay buffer ----------------------------------------------------
def _is_dp_zarr(p: Path) -> bool:
    if p.is_dir():  # meta/ and data/ alone would match a LeRobot folder too
        return (p / "meta" / "episode_ends").exists() and (p / "data").is_dir()
    if p.is_file() and zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            return any(n.startswith("meta/episode_ends") for n in z.namelist())
    return False


def _read_dp_zarr(
    p: Path, obs_key: str = "state", action_key: str = "action", extra_keys=(), state_keys=None
):
    from gpi.data.replay import read_replay_buffer, replay_buffer_attrs

    state_keys = list(state_keys or [obs_key])
    keys = (*state_keys, action_key, *extra_keys)
    buf = read_replay_buffer(p, keys=tuple(dict.fromkeys(keys)))
    ends = buf.episode_ends
    obs_key = "+".join(state_keys)
    if len(state_keys) > 1:  # several: concatenated (one key is used as stored, no copy)
        buf.data[obs_key] = np.concatenate(
            [buf.data[k].reshape(len(buf.data[k]), -1) for k in state_keys], 1
        )
    return DemoSet(
        observations=_split(buf.data[obs_key], ends),
        actions=_split(buf.data[action_key], ends),
        format="dp-zarr",
        path=str(p),
        extras={k: _split(buf.data[k], ends) for k in extra_keys},
        # the root group's attributes: provenance of generated files (gpi data generate)
        info={"obs_key": obs_key, "action_key": action_key, **replay_buffer_attrs(p)},
    )


# -- gpi's episode npz -------------------------------------------------------------------
def _is_gpi_npz(p: Path) -> bool:
    if not (p.is_file() and p.suffix == ".npz"):
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            return "episode_ends" in z.files
    except (OSError, ValueError):
        return False


_OBS_KEYS = ("observations", "states", "state")
_ACTION_KEYS = ("actions", "action")


def _read_gpi_npz(p: Path, state_keys=None, action_key: str | None = None) -> DemoSet:
    from gpi.io import _META_KEY, read_npz

    try:
        with np.load(p, allow_pickle=False) as z:
            has_header = _META_KEY in z.files
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a readable npz file without pickle ({exc})") from None
    if has_header:
        arrays, meta = read_npz(p)
    else:
        with np.load(p, allow_pickle=False) as z:
            arrays, meta = {k: z[k] for k in z.files}, {}
    if "episode_ends" not in arrays:
        raise ValueError(f"{p}: no episode_ends array")
    ends = np.asarray(arrays.pop("episode_ends"), np.int64)
    if ends.ndim != 1 or ends.size == 0 or np.any(np.diff(np.r_[0, ends]) <= 0):
        raise ValueError(f"{p}: episode_ends must be increasing positive ends")
    obs_key = next((k for k in _OBS_KEYS if k in arrays), None)
    act_key = action_key or next((k for k in _ACTION_KEYS if k in arrays), None)
    for k in [*(state_keys or []), action_key]:
        if k is not None and k not in arrays:
            raise ValueError(f"{p}: no array {k!r}; it has {sorted(arrays)}")
    if state_keys:  # several: concatenated, named "a+b"
        arrays["+".join(state_keys)] = np.concatenate(
            [arrays[k].reshape(len(arrays[k]), -1) for k in state_keys], axis=1
        )
        obs_key = "+".join(state_keys)
        for k in state_keys:
            if k != obs_key:
                arrays.pop(k)
    if obs_key is None or act_key is None:
        raise ValueError(f"{p}: expected observations {_OBS_KEYS} and actions {_ACTION_KEYS}")
    N, E = int(ends[-1]), ends.size
    extras, info = {}, dict(meta)
    for k, v in arrays.items():
        if k in (obs_key, act_key):
            if len(v) != N:
                raise ValueError(f"{p}: {k} has {len(v)} rows, episode_ends says {N}")
        elif v.ndim and len(v) == N and N != E:
            extras[k] = _split(v, ends)
        elif v.ndim and len(v) == E:
            info[k] = v  # one value per episode (goals, success, …)
        else:
            info[k] = v
    return DemoSet(
        observations=_split(arrays[obs_key], ends),
        actions=_split(arrays[act_key], ends),
        format="gpi-npz",
        path=str(p),
        extras=extras,
        info=info,
    )


# -- one array per episode and key -----------------------------------------------------
def _episode_ids(files) -> list[int]:
    ids = set()
    for k in files:
        head = k.split("/")[0]
        if head.startswith("demo") and head[4:].isdigit() and "/" in k:
            ids.add(int(head[4:]))
    return sorted(ids)


def _is_episodes_npz(p: Path) -> bool:
    if not (p.is_file() and p.suffix == ".npz"):
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            return bool(_episode_ids(z.files)) and "episode_ends" not in z.files
    except (OSError, ValueError):
        return False


def _read_episodes_npz(p: Path, state_keys=None, action_key: str | None = None) -> DemoSet:
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a readable npz file without pickle ({exc})") from None
    with z:
        ids = _episode_ids(z.files)
        if not ids:
            raise ValueError(f"{p}: no demo{{i}}/observations arrays")
        keys = sorted({k.split("/", 1)[1] for k in z.files if "/" in k})
        for need in ("observations", "actions"):
            missing = [i for i in ids if f"demo{i}/{need}" not in z.files]
            if missing:
                raise ValueError(f"{p}: demo{missing[0]}/{need} is missing")
        per = {k: [np.asarray(z[f"demo{i}/{k}"]) for i in ids] for k in keys
               if all(f"demo{i}/{k}" in z.files for i in ids)}  # fmt: skip
    state_keys, action_key = list(state_keys or ["observations"]), action_key or "actions"
    for k in [*state_keys, action_key]:
        if k not in per:
            raise ValueError(f"{p}: no demo{{i}}/{k} arrays; keys: {sorted(per)}")
    obs = [np.concatenate([per[k][i].reshape(len(per[k][i]), -1) for k in state_keys], 1)
           for i in range(len(ids))] if len(state_keys) > 1 else per[state_keys[0]]  # fmt: skip
    act = per[action_key]
    extras = {k: v for k, v in per.items() if k not in (*state_keys, action_key)}
    return DemoSet(obs, act, "episodes-npz", str(p), extras=extras, info={"episode_ids": ids})


register_reader("dp-zarr", _is_dp_zarr, _read_dp_zarr)
register_reader("episodes-npz", _is_episodes_npz, _read_episodes_npz)
register_reader("gpi-npz", _is_gpi_npz, _read_gpi_npz)


# -- robomimic's HDF5 (gpi.data.robomimic) ---------------------------------------------
def _is_robomimic(p: Path) -> bool:
    if not (p.is_file() and p.suffix in (".hdf5", ".h5")):
        return False
    try:
        import h5py

        with h5py.File(p, "r") as f:
            return "data" in f and "env_args" in f["data"].attrs
    except (ImportError, OSError):
        return False


def _read_robomimic(p: Path, obs_keys=None, filter_key=None, state_keys=None, action_key=None):
    from gpi.data.robomimic import read_robomimic

    if action_key not in (None, "actions"):
        raise ValueError(f"{p}: robomimic demos hold their actions in 'actions', "
                         f"not {action_key!r}")  # fmt: skip
    return read_robomimic(p, obs_keys=state_keys or obs_keys, filter_key=filter_key)


register_reader("robomimic", _is_robomimic, _read_robomimic)


# -- ALOHA / ACT episode files (gpi.data.aloha) -------------------------------------------
def _is_aloha(p: Path) -> bool:
    from gpi.data.aloha import is_aloha

    return is_aloha(p)


def _read_aloha(p: Path, state_keys=None, action_key=None, image_keys=()):
    from gpi.data.aloha import read_aloha

    return read_aloha(p, state_keys=state_keys, action_key=action_key, image_keys=image_keys)


register_reader("aloha", _is_aloha, _read_aloha)


# -- LeRobot and Minari folders ----------------------------------------------------------
def _is_lerobot(p: Path) -> bool:
    from gpi.data.lerobot import is_lerobot

    return is_lerobot(p)


def _read_lerobot(p: Path, state_keys=None, action_key=None, image_keys=(), episodes=None):
    from gpi.data.lerobot import read_lerobot

    return read_lerobot(p, state_keys or ("observation.state",), action_key or "action",
                        image_keys=image_keys, episodes=episodes)  # fmt: skip


def _is_minari(p: Path) -> bool:
    from gpi.data.minari_reader import is_minari

    return is_minari(p)


def _read_minari(p: Path, state_keys=None, action_key=None):
    from gpi.data.minari_reader import read_minari

    return read_minari(p, state_keys=state_keys, action_key=action_key)


register_reader("lerobot", _is_lerobot, _read_lerobot)
register_reader("minari", _is_minari, _read_minari)
