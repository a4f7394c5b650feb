"""Minari datasets (Farama's offline-RL format) as demonstrations.

A Minari dataset is a folder `<datasets root>/<dataset id>/data` holding
`metadata.json` and the episodes (`main_data.hdf5`, or arrow files). Each
episode stores T+1 observations and T actions; the demonstration pairs the
observation at which each action was taken with it, so the last observation
(after the last action) is dropped. Dict observations are flattened by the
chosen keys, in order ("a/b" reaches into a nested Dict).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gpi.data.types import DemoSet, damaged, reads_data, step_array

__all__ = ["is_minari", "minari_data_dir", "read_minari"]


def minari_data_dir(p: Path) -> Path | None:
    """The `data` folder of a Minari dataset given it or the dataset's folder."""
    for d in (p, p / "data"):
        if d.is_dir() and (d / "metadata.json").is_file():
            try:
                meta = json.loads((d / "metadata.json").read_text())
            except (OSError, json.JSONDecodeError):
                return None
            if isinstance(meta, dict) and "dataset_id" in meta:
                return d
    return None


def is_minari(p: Path) -> bool:
    return minari_data_dir(p) is not None


def _pick(obs, key: str, where: str) -> np.ndarray:
    node = obs
    for part in key.split("/"):
        if not isinstance(node, dict) or part not in node:
            have = sorted(node) if isinstance(node, dict) else "an array"
            raise ValueError(f"{where}: no observation key {key!r}; it has {have}")
        node = node[part]
    if isinstance(node, dict):
        raise ValueError(f"{where}: observation key {key!r} is a Dict {sorted(node)}: name one")
    a = step_array(node, f"{where}: observation {key!r}")
    return a.reshape(len(a), -1)


def _episodes(dataset, p: Path):
    """The dataset's episodes; a failure reading one names it (main_data.hdf5 cut
    short, an episode without actions, more episodes listed than stored)."""
    it, n = iter(dataset.iterate_episodes()), 0
    while True:
        try:
            ep = next(it)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - h5py's and minari's, for this episode
            where = f"{p}: episode {n} of {dataset.total_episodes}"
            raise damaged(where, "damaged or missing", exc) from None
        n += 1
        yield ep


@reads_data("minari")
def read_minari(path: str | Path, state_keys=None, action_key: str | None = None):
    """A Minari dataset as a `DemoSet`. state_keys: keys of Dict observations,
    concatenated (default "observation" when the Dict has it); Box observations
    take none. action_key: Minari stores one action array ("actions")."""
    p = Path(path)
    data = minari_data_dir(p)
    if data is None:
        raise ValueError(f"{p}: not a Minari dataset (no data/metadata.json with a dataset_id)")
    if action_key not in (None, "actions", "action"):
        raise ValueError(
            f"{p}: Minari episodes hold one action array ('actions'), not {action_key!r}"
        )
    try:
        import minari
    except ImportError:
        raise ValueError("Minari datasets need minari: pip install 'minari[hdf5]'") from None
    try:
        dataset = minari.MinariDataset(data)
    except Exception as exc:  # noqa: BLE001 - minari's own errors for a damaged folder
        raise damaged(p, "damaged Minari dataset", exc) from None
    keys = [state_keys] if isinstance(state_keys, str) else (list(state_keys or []) or None)
    obs, act, rewards, ids = [], [], [], []
    for ep in _episodes(dataset, p):
        where = f"{p}: episode {ep.id}"
        o = ep.observations
        if isinstance(o, dict):
            if keys is None:
                if "observation" not in o:
                    raise ValueError(
                        f"{where}: Dict observations {sorted(o)}: name the state keys (--state-key)"
                    )
                keys = ["observation"]
            X = np.concatenate([_pick(o, k, where) for k in keys], axis=1)
        else:
            if keys:
                raise ValueError(
                    f"{where}: observations are one array; --state-key {keys} names Dict keys"
                )
            X = step_array(o, f"{where}: observations").reshape(len(o), -1)
        A = step_array(ep.actions, f"{where}: actions").reshape(len(ep.actions), -1)
        if len(X) != len(A) + 1:
            raise ValueError(
                f"{where}: {len(X)} observations for {len(A)} actions "
                "(Minari stores one more observation than actions)"
            )
        obs.append(X[:-1])
        act.append(A)
        rewards.append(np.asarray(ep.rewards, np.float64))
        ids.append(int(ep.id))
    if not obs:
        raise ValueError(f"{p}: the Minari dataset has no episodes")
    spec = dataset.spec
    return DemoSet(
        observations=obs,
        actions=act,
        format="minari",
        path=str(p),
        extras={"rewards": rewards},
        info={
            "dataset_id": spec.dataset_id,
            "env_id": getattr(spec.env_spec, "id", None) if spec.env_spec else None,
            "state_keys": keys or ["observation"],  # a Box observation is "observation"
            "action_key": "actions",
            "episode_ids": ids,
        },
    )
