"""GPI from any dataset: `fit_from_data(path, …)` → a `DataPolicy` that acts in the
dataset's own units, saved as one npz (no pickle).

The dataset is read through `gpi.data.load_demos` (LeRobot, the Diffusion Policy
zarr, robomimic HDF5, Minari, npz). Its state is the named keys concatenated;
the metric, unless given, is one Euclidean term over the whole state. Actions are
of one of two kinds:

* "delta": the action displaces the actuated state coordinates (a velocity per
  step): GPI composes it directly;
* "target": the action is where the actuated coordinates should go (joint
  position targets, as most LeRobot arms record): GPI works on the offset
  u = a − x[actuated] and `act` returns x[actuated] + π(x).

`actuated` says which state coordinate each action coordinate drives. Without it:
every coordinate when the state and action have the same size, else the state
coordinates whose feature names equal the action's (LeRobot lists both).
"""

from __future__ import annotations

import os

import numpy as np

from gpi.data import load_demos
from gpi.data.registry import format_names
from gpi.demos import actuated_to_list, parse_actuated, real_array
from gpi.metrics import Euclidean, parse_metric_spec
from gpi.policy import GPIPolicy

__all__ = ["ACTION_KINDS", "DataPolicy", "fit_from_data"]

ACTION_KINDS = ("delta", "target")
def _read(path, format: str, state_keys, action_key):
    if format not in format_names():
        raise ValueError(f"format: expected one of {format_names()}, got {format!r}")
    return load_demos(path, format=format, state_keys=state_keys, action_key=action_key)


def _state_keys(demos) -> list[str]:
    """The names of the arrays the state was read from, as the reader records them (a
    policy file keeps them: LeRobot's plugin looks these keys up in its batch)."""
    keys = demos.info.get("state_keys") or demos.info.get("obs_keys")
    if not keys or not all(isinstance(k, str) and k for k in keys):
        raise ValueError(f"{demos.path}: the {demos.format} reader recorded no state keys")
    return list(keys)


def _names(demos, which: str) -> list[str] | None:
    """Flat feature names of the state (which="state") or action, where the file has them."""
    names = demos.info.get("feature_names")
    if not isinstance(names, dict):
        return None
    keys = demos.info.get("state_keys") if which == "state" else [demos.info.get("action_key")]
    out: list[str] = []
    for k in keys or []:
        if names.get(k) is None:
            return None
        out += list(names[k])
    return out


def _default_actuated(n: int, m: int, state_names, action_names) -> list[int]:
    if n == m:
        return list(range(n))
    if state_names and action_names and all(a in state_names for a in action_names):
        return [state_names.index(a) for a in action_names]
    raise ValueError(
        f"actuated: the state has {n} coordinates and the action {m}; say which state "
        "coordinate each action coordinate drives (--actuated I …, 'none' for one that "
        "drives none)"
    )


class DataPolicy:
    """A GPIPolicy fitted on a dataset, with what it takes to act in its units:
    `act(state)` for a state (n,) or a batch (B, n); `explain(state)` as GPIPolicy's."""

    def __init__(self, policy: GPIPolicy, meta: dict):
        self.policy = policy
        self.meta = meta
        self.action_kind = meta["action_kind"]

    @property
    def state_dim(self) -> int:
        return int(self.meta["state_dim"])

    def act(self, state) -> np.ndarray:
        X = real_array(state, "state")
        batch = X if X.ndim == 2 else X[None]
        if batch.shape[1] != self.state_dim:
            raise ValueError(
                f"state: expected {self.state_dim} coordinates "
                f"({self.meta['state_keys']}), got {batch.shape[1]}"
            )
        u = self.policy.act_batch(batch)
        if self.action_kind == "target":
            u = u + batch[:, np.asarray(self.meta["actuated"], np.int64)]
        return u if X.ndim == 2 else u[0]

    def explain(self, state) -> dict:
        return self.policy.explain(np.asarray(state, np.float64))

    def reset(self, seed=None, env_ids=None) -> None:
        """Stateless: nothing to forget."""

    def save(self, path: str | os.PathLike) -> None:
        self.policy.save(path, metadata={"kind": "data", **self.meta})

    @classmethod
    def load(cls, path: str | os.PathLike) -> DataPolicy:
        policy = GPIPolicy.load(path)
        meta = dict(policy.metadata_)
        if meta.pop("kind", None) != "data" or meta.get("action_kind") not in ACTION_KINDS:
            raise ValueError(
                f"{path}: not a policy file of `gpi fit --data` (no dataset metadata inside)"
            )
        if meta.get("actuated") != actuated_to_list(policy.demos_.actuated):
            # `act` adds the state's actuated coordinates to target actions by this list
            raise ValueError(f"{path}: field 'actuated' {meta.get('actuated')!r} of the dataset "
                             "metadata is not the fitted policy's "
                             f"{actuated_to_list(policy.demos_.actuated)}")  # fmt: skip
        return cls(policy, meta)

    def to_dict(self) -> dict:
        return {"name": "gpi", **{k: self.meta[k] for k in ("source", "format", "action_kind")}}


def fit_from_data(
    path: str | os.PathLike,
    *,
    format: str = "auto",
    state_keys=None,
    action_key: str | None = None,
    metric: str | None = None,
    actuated=None,
    action_kind: str = "delta",
    **policy_params,
) -> DataPolicy:
    """Read the dataset at `path`, fit GPI on it; `metric`: a spec of
    `gpi.metrics.parse_metric_spec` (None: Euclidean over the whole state);
    `policy_params`: GPIPolicy's (k, beta, lambda1, lambda2, backend, …)."""

    if action_kind not in ACTION_KINDS:
        raise ValueError(f"action_kind: expected one of {ACTION_KINDS}, got {action_kind!r}")
    demos = _read(path, format, state_keys, action_key)
    states = [np.asarray(o, np.float64).reshape(len(o), -1) for o in demos.observations]
    actions = [np.asarray(a, np.float64).reshape(len(a), -1) for a in demos.actions]
    n, m = states[0].shape[1], actions[0].shape[1]
    state_names, action_names = _names(demos, "state"), _names(demos, "action")
    if actuated is None:
        actuated = _default_actuated(n, m, state_names, action_names)
    idx = parse_actuated(actuated, n)
    if len(idx) != m:
        raise ValueError(f"actuated: {len(idx)} entries for {m} action coordinates")
    if action_kind == "target":
        if np.any(idx < 0):
            raise ValueError(
                "actuated: a target action must name the state coordinate it "
                "sets (no 'none' entries with --action-kind target)"
            )
        actions = [a - s[:, idx] for s, a in zip(states, actions)]
    spec = metric or f"euclidean:0-{n - 1}"
    policy = GPIPolicy(
        metric=parse_metric_spec(spec, n, state_names) if metric else Euclidean(),
        actuated=actuated_to_list(idx),
        **policy_params,
    ).fit(states, actions)
    info = demos.info
    meta = {
        "source": str(path),
        "format": demos.format,
        "state_keys": _state_keys(demos),
        "action_key": info.get("action_key", "actions"),
        "state_names": state_names,
        "action_names": action_names,
        "metric_spec": spec,
        "action_kind": action_kind,
        "actuated": actuated_to_list(idx),
        "state_dim": n,
        "action_dim": m,
        "fps": info.get("fps"),
        "n_episodes": demos.n_episodes,
        "n_steps": demos.n_steps,
    }
    return DataPolicy(policy, meta)
