"""gpi's episode npz (`gpi data generate …`, the embedded PushT demos), the "gpi-npz"
reader of `gpi.data.load_demos`: flat arrays with `episode_ends`, observations under
"observations", "states" or "state", actions under "actions" or "action", other
per-step arrays as extras and per-episode arrays (length E) in `info`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpi.data.types import DemoSet, reads_data, split_episodes, step_array
from gpi.io import _META_KEY, read_npz, write_npz

__all__ = ["is_gpi_npz", "read_gpi_npz", "write_gpi_npz"]

_OBS_KEYS = ("observations", "states", "state")
_ACTION_KEYS = ("actions", "action")


def is_gpi_npz(p: Path) -> bool:
    """An npz file (readable without pickle) with an `episode_ends` array."""
    if not (p.is_file() and p.suffix == ".npz"):
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            return "episode_ends" in z.files
    except (OSError, ValueError):
        return False


@reads_data("gpi-npz")
def read_gpi_npz(p: Path, state_keys=None, action_key: str | None = None) -> DemoSet:
    """The file as a `DemoSet` (module doc); `state_keys`: arrays concatenated in order
    as the observations, `action_key`: the actions' array."""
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
            extras[k] = split_episodes(v, ends)
        elif v.ndim and len(v) == E:
            info[k] = v  # one value per episode (goals, success, …)
        else:
            info[k] = v
    # the arrays' own names (a policy fitted on them stores these as its state keys)
    info["state_keys"] = list(state_keys) if state_keys else [obs_key]
    info["action_key"] = act_key
    return DemoSet(
        observations=split_episodes(step_array(arrays[obs_key], f"{p}: {obs_key}"), ends),
        actions=split_episodes(step_array(arrays[act_key], f"{p}: {act_key}"), ends),
        format="gpi-npz",
        path=str(p),
        extras=extras,
        info=info,
    )


def write_gpi_npz(demos: DemoSet, path, per_episode: tuple[str, ...] = ()) -> Path:
    """`demos` as the file `read_gpi_npz` reads back (atomically): observations,
    actions and extras flat with `episode_ends`, the `per_episode` keys of `info` as
    arrays of one value per episode, the rest of `info` as the JSON header."""
    ends = np.cumsum([len(o) for o in demos.observations])
    arrays = {
        "observations": np.concatenate(demos.observations),
        "actions": np.concatenate(demos.actions),
        "episode_ends": ends,
        **{k: np.concatenate(v) for k, v in demos.extras.items()},
    }
    meta = {}
    for key, value in demos.info.items():
        if key in per_episode:
            value = np.asarray(value)
            if len(value) != demos.n_episodes:
                raise ValueError(f"info[{key!r}]: {len(value)} values, {demos.n_episodes} episodes")
            arrays[key] = value
        else:
            meta[key] = value
    return write_npz(path, arrays, meta)
