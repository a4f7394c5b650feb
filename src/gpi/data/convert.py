"""`gpi data convert`: any readable demonstrations → LeRobot v3.0, Minari or robomimic HDF5.

The source is read through `load_demos` (so every format gpi reads converts);
its state becomes the target's state array and its actions the actions:

* lerobot: `observation.state`, `action` (float32 where every value survives it,
  as a float32 source's do, else float64: the values are kept bit for bit; names
  kept where the source has them) and, with `image_key`, the source's frames as the video
  `observation.image` (AV1, as LeRobot records);
* minari: Box observations (float64) and actions (float32 or float64, by the same
  rule); Minari stores one observation more than
  actions, and a demonstration file holds none after its last action, so the
  last observation is repeated there (said in the dataset's description);
* gpi-npz: gpi's own episodes file (float64 arrays, `episode_ends`, a JSON header
  with a SHA-256), what `gpi fit --data` and every task's `--demos` read;
* robomimic: `data/demo_i` with `obs/state`, `actions`, zero rewards, `dones` at
  the end and `states` = the observations (not a simulator state: such a file
  cannot be replayed, and its env_args say so).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from gpi.data.gpi_npz import write_gpi_npz
from gpi.data.lerobot import write_lerobot
from gpi.data.registry import find_reader, load_demos
from gpi.data.robomimic import write_robomimic
from gpi.data.types import DataError, DemoSet

__all__ = ["TARGETS", "convert_demos", "lossless_float"]

TARGETS = ("lerobot", "minari", "robomimic", "gpi-npz")
# the PushT zarr's 5-D state, as gym-pusht names it
PUSHT_STATE_NAMES = ["agent_x", "agent_y", "block_x", "block_y", "block_angle"]


def convert_demos(
    src: str | Path,
    dest: str | Path,
    to: str,
    format: str = "auto",
    state_keys=None,
    action_key: str | None = None,
    image_key: str | None = None,
    max_episodes: int | None = None,
    fps: int | None = None,
    task: str = "",
) -> Path:
    """Convert `src` into format `to` at `dest` (a new folder for lerobot and minari,
    a new .hdf5 for robomimic). Returns the path written."""
    if to not in TARGETS:
        raise ValueError(f"--to: expected one of {TARGETS}, got {to!r}")
    # absolute: Minari joins its datasets folder to a relative name a second time
    dest = Path(dest).expanduser().absolute()
    if dest.exists() or dest.is_symlink():
        raise ValueError(f"{dest}: exists; choose a new path")
    if to == "robomimic" and dest.suffix not in (".hdf5", ".h5"):
        raise ValueError(f"{dest}: a robomimic file is named .hdf5 (or .h5)")
    if to == "gpi-npz" and dest.suffix != ".npz":
        raise ValueError(f"{dest}: a gpi episodes file is named .npz")
    if fps is not None and not fps > 0:
        raise ValueError(f"--fps: expected a rate > 0, got {fps}")
    # what only one target writes is refused for the others (it would be dropped)
    if fps is not None and to not in ("lerobot",):
        raise ValueError(f"--fps: --to {to} stores no frame rate (--to lerobot does)")
    if task and to != "lerobot":
        raise ValueError(f"--task: --to {to} stores no task text (--to lerobot does)")
    if image_key is not None and to != "lerobot":
        raise ValueError(f"--image-key: --to {to} writes states and actions only (frames: "
                         "--to lerobot)")  # fmt: skip
    if to == "minari" and not re.fullmatch(r"[^/]+-v\d+", dest.name):
        raise ValueError(f"{dest}: a Minari dataset's folder is its id, NAME-vN "
                         "(e.g. pusht-human-v0)")  # fmt: skip
    src = Path(src)
    options = {}
    reader = find_reader(src, format)
    if image_key is not None:
        if reader.name == "dp-zarr":
            options["extra_keys"] = (image_key,)
        elif reader.name == "lerobot":
            options["image_keys"] = (image_key,)
        else:
            raise ValueError(f"--image-key: the {reader.name} reader has no image arrays")
    demos = load_demos(src, reader.name, state_keys=state_keys, action_key=action_key, **options)
    n = demos.n_episodes if max_episodes is None else min(max_episodes, demos.n_episodes)
    if n < 1:
        raise ValueError(f"--max-episodes: expected >= 1, got {max_episodes}")
    obs = [np.asarray(o).reshape(len(o), -1) for o in demos.observations[:n]]
    act = [np.asarray(a).reshape(len(a), -1) for a in demos.actions[:n]]
    for what, arrays in (("state", obs), ("action", act)):
        for i, x in enumerate(arrays):
            bad = ~np.isfinite(x).all(axis=1)
            if bad.any():
                raise DataError(f"{src}: episode {i}: non-finite {what} at step "
                                f"{int(np.argmax(bad))} (NaN or inf)")  # fmt: skip
    images = demos.extras.get(image_key)[:n] if image_key else None
    names = demos.info.get("feature_names") or {}
    state_names = _flat_names(names, demos.info.get("state_keys"))
    if state_names is None and reader.name == "dp-zarr" and obs[0].shape[1] == 5:
        state_names = PUSHT_STATE_NAMES  # the Diffusion Policy PushT layout
    action_names = _flat_names(names, [demos.info.get("action_key")])
    rate = fps or demos.info.get("fps") or 10
    if not rate > 0:
        raise DataError(f"{src}: fps {rate}; pass --fps")
    dest.parent.mkdir(parents=True, exist_ok=True)
    # the source's name, not where it lay on the machine that converted it
    if to == "lerobot":
        return _to_lerobot(dest, obs, act, images, state_names, action_names, int(rate), task)
    if to == "minari":
        return _to_minari(dest, obs, act, src.name)
    if to == "gpi-npz":
        info = {"source": src.name, "state_keys": demos.info.get("state_keys"),
                "action_key": demos.info.get("action_key")}  # fmt: skip
        return write_gpi_npz(DemoSet(obs, act, "gpi-npz", str(dest), info=info), dest)
    return _to_robomimic(dest, obs, act, src.name)


def _flat_names(names: dict, keys) -> list[str] | None:
    out: list[str] = []
    for k in keys or []:
        if not names.get(k):
            return None
        out += list(names[k])
    return out or None


def lossless_float(arrays: list[np.ndarray]) -> str:
    """"float32" when every value survives float32 (a float32 source), else "float64":
    a conversion keeps the values it was given, bit for bit."""
    for x in arrays:
        x = np.asarray(x, np.float64)
        if not np.array_equal(x.astype(np.float32).astype(np.float64), x):
            return "float64"
    return "float32"


def _to_lerobot(dest, obs, act, images, state_names, action_names, fps, task) -> Path:
    features = {
        "observation.state": {"dtype": lossless_float(obs), "shape": [obs[0].shape[1]],
                              "names": state_names},
        "action": {"dtype": lossless_float(act), "shape": [act[0].shape[1]],
                   "names": action_names},
    }  # fmt: skip
    episodes = [{"observation.state": o, "action": a} for o, a in zip(obs, act)]
    if images is not None:
        frames = [np.asarray(x) for x in images]
        if frames[0].ndim != 4 or frames[0].shape[-1] != 3:
            raise ValueError(f"--image-key: expected (T, H, W, 3) frames, got {frames[0].shape}")
        features["observation.image"] = {
            "dtype": "video",
            "shape": list(frames[0].shape[1:]),
            "names": ["height", "width", "channel"],
        }
        for i, (ep, f) in enumerate(zip(episodes, frames)):
            ep["observation.image"] = _as_uint8(f, f"episode {i}")
    return write_lerobot(dest, episodes, features, fps=fps, task=task)


def _as_uint8(frames: np.ndarray, where: str) -> np.ndarray:
    """uint8 frames; floats in [0, 1] are scaled by 255, others taken as 0–255.
    Non-finite pixels are refused (one NaN made the range test false and every
    frame white)."""
    if frames.dtype == np.uint8:
        return frames
    if frames.dtype.kind not in "biuf":
        raise DataError(f"{where}: frames hold {frames.dtype} values, not pixels")
    bad = ~np.isfinite(frames).reshape(len(frames), -1).all(axis=1)
    if bad.any():
        raise DataError(f"{where}: frame {int(np.argmax(bad))} has non-finite pixels")
    scale = 255.0 if float(np.max(frames)) <= 1.0 else 1.0
    return np.clip(np.rint(frames * scale), 0, 255).astype(np.uint8)


def _to_minari(dest: Path, obs, act, source: str) -> Path:
    """A Minari dataset folder at `dest` (its id: the folder's name)."""
    try:
        import gymnasium as gym
        import minari
        from minari.data_collector.episode_buffer import EpisodeBuffer
    except ImportError:
        raise ValueError("--to minari needs minari: pip install 'minari[hdf5]'") from None
    a_lo = np.min([a.min(0) for a in act], axis=0)
    a_hi = np.max([a.max(0) for a in act], axis=0)
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs[0].shape[1],), dtype=np.float64)
    a_dtype = np.dtype(lossless_float(act))
    act_space = gym.spaces.Box(a_lo.astype(a_dtype), a_hi.astype(a_dtype), dtype=a_dtype)
    buffers = [
        EpisodeBuffer(
            id=i,
            observations=np.concatenate([o, o[-1:]]).astype(np.float64),
            actions=a.astype(a_dtype),
            rewards=[0.0] * len(a),
            terminations=[False] * (len(a) - 1) + [True],
            truncations=[False] * len(a),
        )
        for i, (o, a) in enumerate(zip(obs, act))
    ]
    root = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        minari.create_dataset_from_buffers(
            dest.name,
            buffers,
            observation_space=obs_space,
            action_space=act_space,
            algorithm_name="demonstrations converted by gpi data convert",
            description=f"converted from {source}; each episode's last observation is "
            "repeated (the source holds none after the last action)",
        )
        os.replace(root / dest.name, dest)
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
        shutil.rmtree(root, ignore_errors=True)
    return dest


def _to_robomimic(dest: Path, obs, act, source: str) -> Path:
    episodes = []
    for o, a in zip(obs, act):
        T = len(a)
        dones = np.zeros(T, np.int64)
        dones[-1] = 1
        nxt = np.concatenate([o[1:], o[-1:]])
        episodes.append(
            {
                "actions": a,
                "states": o,
                "rewards": np.zeros(T),
                "dones": dones,
                "obs": {"state": o},
                "next_obs": {"state": nxt},
            }
        )
    env_args = {
        "env_name": None,
        "type": None,
        "env_kwargs": {},
        "gpi_note": f"converted from {source}: states are observations, not "
        "simulator states (not replayable)",
    }
    write_robomimic(dest, episodes, env_args)
    return dest
