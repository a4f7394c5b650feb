"""One array per episode and key, `demo{i}/observations`, `demo{i}/actions` (and e.g.
`demo{i}/rewards`, as extras), as the Adroit human demonstrations are stored: the
"episodes-npz" reader of `gpi.data.load_demos`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpi.data.types import DemoSet, reads_data, step_array

__all__ = ["is_episodes_npz", "read_episodes_npz"]


def _episode_ids(files) -> list[int]:
    ids = set()
    for k in files:
        head = k.split("/")[0]
        if head.startswith("demo") and head[4:].isdigit() and "/" in k:
            ids.add(int(head[4:]))
    return sorted(ids)


def is_episodes_npz(p: Path) -> bool:
    """An npz file with `demo{i}/…` arrays and no `episode_ends` (that is gpi's npz)."""
    if not (p.is_file() and p.suffix == ".npz"):
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            return bool(_episode_ids(z.files)) and "episode_ends" not in z.files
    except (OSError, ValueError):
        return False


@reads_data("episodes-npz")
def read_episodes_npz(p: Path, state_keys=None, action_key: str | None = None) -> DemoSet:
    """The file as a `DemoSet`: observations `demo{i}/<state_keys>` (default
    "observations"; several concatenated in order), actions `demo{i}/<action_key>`
    (default "actions"), every other key all episodes have as extras."""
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
    for k in [*state_keys, action_key]:
        per[k] = [step_array(v, f"{p}: demo{i}/{k}") for i, v in zip(ids, per[k])]
    obs = [np.concatenate([per[k][i].reshape(len(per[k][i]), -1) for k in state_keys], 1)
           for i in range(len(ids))] if len(state_keys) > 1 else per[state_keys[0]]  # fmt: skip
    act = per[action_key]
    extras = {k: v for k, v in per.items() if k not in (*state_keys, action_key)}
    info = {"episode_ids": ids, "state_keys": state_keys, "action_key": action_key}
    return DemoSet(obs, act, "episodes-npz", str(p), extras=extras, info=info)
