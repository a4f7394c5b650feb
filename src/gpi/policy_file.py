"""Policy files: a fitted `GPIPolicy` as .npz arrays and a JSON header (no pickle).

`save_policy` writes the demos (states, actions, episode ends) and a header with the
parameters, the fitted metric, the actuated map, the distance unit and the caller's
metadata, under a SHA-256 over all of it (`gpi.io.write_npz`); `load_policy` checks
every field (shapes, index ranges, finiteness, consistency) and names the file and
the field of a bad one, then rebuilds the policy acting exactly as it did.
"""

from __future__ import annotations

import os

import numpy as np

from gpi.demos import Demos, actuated_to_list
from gpi.io import read_npz, write_npz
from gpi.metrics import as_state_metric, metric_from_dict, user_metric_names

__all__ = ["FORMAT", "load_policy", "read_policy_metadata", "save_policy"]

FORMAT = "gpi-policy/1"


def save_policy(policy, path: str | os.PathLike, metadata: dict | None = None) -> None:
    """Write fitted `policy` to `path` (see the module doc)."""
    policy.check_fitted()
    user = user_metric_names(policy.metric_)
    if user:
        raise ValueError(
            f"save: {', '.join(user)} is not one of gpi's built-in metrics; a policy file "
            "names its metric by kind and loads the built-in class of that name, so it "
            "cannot hold this one (a subclass would come back as its parent)"
        )
    d = policy.demos_
    meta = {
        "metadata": metadata or {},
        "format": FORMAT,
        "params": policy.get_config(),
        "fitted_metric": policy.metric_.to_dict(),
        "actuated": actuated_to_list(d.actuated),
        "derived_actions": bool(d.derived_actions),
        "distance_unit_": policy.distance_unit_,
    }
    arrays = {"states": d.states, "actions": d.actions, "ends": d.ends}
    write_npz(path, arrays, meta)


def load_policy(cls, path: str | os.PathLike):
    """The `cls` (GPIPolicy) saved at `path` (see the module doc)."""
    arrays, meta = _read_policy_file(path)
    p = dict(meta["params"])
    p.setdefault("precision", "float64")  # files from before the option kept float64
    p.setdefault("check_stability", False)  # files from before the check
    p.setdefault("stationary_tol", 0.0)  # files from before the option
    p.setdefault("weighting", "softmax")  # files from before the option
    p.setdefault("composition", "average")  # files from before the option
    p.setdefault("mode_agreement", 0.5)
    unknown = sorted(set(p) - set(cls().get_params()))
    if unknown:
        raise _field(path, "params", f"unknown parameter(s) {unknown}")
    try:
        p["metric"] = metric_from_dict(p["metric"]) if p.get("metric") is not None else None
        metric = metric_from_dict(meta["fitted_metric"])
        policy = cls(**p)
        policy._check_params()
    except (ValueError, TypeError, KeyError) as exc:
        raise _field(path, "params", str(exc)) from None
    ends = arrays["ends"].astype(np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    demos = Demos(
        states=arrays["states"],
        actions=arrays["actions"],
        starts=starts,
        ends=ends,
        actuated=np.array([-1 if i is None else i for i in meta["actuated"]], np.int64),
        derived_actions=bool(meta["derived_actions"]),
    )
    try:
        policy.metric_ = as_state_metric(metric, demos.state_dim)
    except (ValueError, TypeError) as exc:
        raise _field(path, "fitted_metric", str(exc)) from None
    if policy.metric_.dim != demos.state_dim:
        raise _field(path, "fitted_metric", f"built for {policy.metric_.dim}-D states, "
                     f"the file holds {demos.state_dim}-D states")  # fmt: skip
    gain = policy.attraction_gain
    if gain is not None and len(gain) != demos.action_dim:
        raise _field(path, "params", f"attraction_gain: {len(gain)} values for "
                     f"{demos.action_dim} action coordinates")  # fmt: skip
    try:
        policy.demos_ = policy._checked_geometry(demos)
        policy._index_demos()
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    policy.distance_unit_ = float(meta["distance_unit_"])
    policy._tabulate_tangents()
    policy.metadata_ = meta.get("metadata", {})
    return policy


def read_policy_metadata(path: str | os.PathLike) -> dict:
    """The metadata a policy file carries (`save_policy`'s `metadata`), the file checked
    as `load_policy` checks it, without building the policy."""
    _, meta = _read_policy_file(path)
    out = meta.get("metadata", {})
    if not isinstance(out, dict):
        raise _field(path, "metadata", f"expected a JSON object, got {type(out).__name__}")
    return out


def _field(path, name: str, problem: str) -> ValueError:
    return ValueError(f"{path}: field {name!r}: {problem}")


def _read_policy_file(path) -> tuple[dict, dict]:
    """The arrays and header of a policy file, the shape of every field checked."""
    try:
        arrays, meta = read_npz(path, require_checksum=True)
    except (ValueError, UnicodeDecodeError) as exc:  # (JSONDecodeError is a ValueError)
        raise ValueError(f"{path}: not a readable gpi policy file ({exc})") from None
    if not isinstance(meta, dict):
        raise _field(path, "header", f"expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    for name in ("states", "actions", "ends"):
        if name not in arrays:
            raise _field(path, name, "missing")
    S, A, ends = arrays["states"], arrays["actions"], arrays["ends"]
    for name, arr in (("states", S), ("actions", A)):
        if arr.ndim != 2 or 0 in arr.shape or arr.dtype.kind != "f":
            raise _field(path, name, f"expected a non-empty 2-D float array, got {arr.dtype} "
                         f"{arr.shape}")  # fmt: skip
        if not np.all(np.isfinite(arr)):
            raise _field(path, name, "contains NaN or inf")
    if A.shape[0] != S.shape[0]:
        raise _field(path, "actions", f"{A.shape[0]} rows for {S.shape[0]} states")
    if ends.ndim != 1 or ends.size == 0 or ends.dtype.kind not in "iu":
        raise _field(path, "ends", f"expected a non-empty 1-D integer array, got {ends.dtype} "
                     f"{ends.shape}")  # fmt: skip
    if ends[0] < 1 or np.any(np.diff(ends) < 1) or ends[-1] != S.shape[0]:
        raise _field(path, "ends", f"expected increasing episode ends from >= 1 to {S.shape[0]}")
    n, m = S.shape[1], A.shape[1]
    for name, kind in (("params", dict), ("fitted_metric", dict), ("actuated", list),
                       ("derived_actions", bool), ("distance_unit_", (int, float))):  # fmt: skip
        v = meta.get(name)
        if not isinstance(v, kind) or (kind is not bool and isinstance(v, bool)):
            raise _field(path, name, f"missing or of the wrong type ({v!r})")
    act = meta["actuated"]
    if len(act) != m:
        raise _field(path, "actuated", f"{len(act)} entries for {m} action coordinates")
    bad = [i for i in act if i is not None and (type(i) is not int or not 0 <= i < n)]
    if bad:
        raise _field(path, "actuated", f"entries must be None or state indices in [0, {n}), "
                     f"got {act}")  # fmt: skip
    seen = [i for i in act if i is not None]
    if not seen:
        raise _field(path, "actuated", "every entry is None")
    if len(set(seen)) != len(seen):
        raise _field(path, "actuated", f"repeated state indices {act}")
    unit = float(meta["distance_unit_"])
    if not (np.isfinite(unit) and unit > 0):
        raise _field(path, "distance_unit_", f"expected a finite number > 0, got {unit!r}")
    if not isinstance(meta.get("metadata", {}), dict):
        raise _field(path, "metadata", "expected a JSON object")
    return arrays, meta
