"""`gpi fit --data`: GPI from any dataset, through a declaration (`gpi.spec.TaskSpec`).

`fit_from_data(path, spec=S)` fits the declared task (`gpi.declared.fit_declared`).
Without a declaration, the command-line flags make one (`spec_from_flags`): the state
is the named keys concatenated (the format's default key without them), split into
parts only where the action drives some coordinates and not others; the metric is
the `--metric` spec over that state (default: one Euclidean term over all of it), the
frame the world's. Actions are of one of two kinds:

* "delta": the action displaces the actuated state coordinates (a velocity per
  step): GPI composes it directly;
* "target": the action is where the actuated coordinates should go (joint
  position targets, as most LeRobot arms record): GPI works on the offset
  u = a − x[actuated] and acts x[actuated] + π(x).

`actuated` says which state coordinate each action coordinate drives. Without it:
every coordinate when the state and action have the same size, else the state
coordinates whose feature names equal the action's (LeRobot lists both).

Either way the result is the one GPI controller (`gpi.control.GPIController`) with
the declaration's adapter and runtime; `gpi.declared.save_declared` writes it and
`gpi.load` reads it back.
"""

from __future__ import annotations

import os

import numpy as np

from gpi.control import GPIController, GPIParams
from gpi.data import load_demos
from gpi.data.registry import format_names
from gpi.declared import fit_declared
from gpi.demos import parse_actuated
from gpi.spec import ACTION_KINDS, NONE, ActionDecl, Part, TaskSpec

__all__ = ["ACTION_KINDS", "fit_from_data", "spec_from_flags"]


def _state_keys(demos) -> list[str]:
    """The names of the arrays the state was read from, as the reader records them."""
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


def _runs(idx: np.ndarray, n: int, key_bounds: list[tuple[str, int, int]]):
    """The state split into parts, in coordinate order: runs of driven coordinates that
    the action takes in the same order, and the undriven stretches between them; no
    part crosses a key. Returns [(key, first, stop, driven)], and the parts the action
    drives, in its order."""
    pos = {int(c): j for j, c in enumerate(idx) if c >= 0}
    parts = []
    for key, a, b in key_bounds:
        c = a
        while c < b:
            e = c + 1
            if c in pos:
                while e < b and e in pos and pos[e] == pos[e - 1] + 1:
                    e += 1
            else:
                while e < b and e not in pos:
                    e += 1
            parts.append((key, a, c, e, c in pos))
            c = e
    return parts


def spec_from_flags(
    path: str | os.PathLike,
    *,
    format: str = "auto",
    state_keys=None,
    action_key: str | None = None,
    metric: str | None = None,
    actuated=None,
    action_kind: str = "delta",
    name: str = "custom",
    **gpi_params,
) -> TaskSpec:
    """The declaration the flags of `gpi fit --data` make (see the module doc);
    `gpi_params`: GPIParams' fields (k, beta, lambda1, lambda2, projection, backend,
    runtime options flat) and stop_at_end."""
    if action_kind not in ACTION_KINDS:
        raise ValueError(f"action_kind: expected one of {ACTION_KINDS}, got {action_kind!r}")
    if format not in format_names():
        raise ValueError(f"format: expected one of {format_names()}, got {format!r}")
    demos = load_demos(path, format=format, state_keys=state_keys, action_key=action_key)
    keys = _state_keys(demos)
    n = int(np.asarray(demos.observations[0]).reshape(len(demos.observations[0]), -1).shape[1])
    m = int(np.asarray(demos.actions[0]).reshape(len(demos.actions[0]), -1).shape[1])
    state_names, action_names = _names(demos, "state"), _names(demos, "action")
    if actuated is None:
        actuated = _default_actuated(n, m, state_names, action_names)
    idx = parse_actuated(actuated, n)
    if len(idx) != m:
        raise ValueError(f"actuated: {len(idx)} entries for {m} action coordinates")
    if action_kind == "target" and np.any(idx < 0):
        raise ValueError(
            "actuated: a target action must name the state coordinate it sets (no 'none' "
            "entries with --action-kind target)"
        )
    widths = [n] if len(keys) == 1 else []
    for k in keys if len(keys) > 1 else ():  # each key's width, read alone
        one = load_demos(path, format=format, state_keys=[k], action_key=action_key)
        widths.append(int(np.asarray(one.observations[0]).reshape(len(one.observations[0]),
                                                                  -1).shape[1]))  # fmt: skip
    if sum(widths) != n:
        raise ValueError(f"{path}: the state keys {keys} have {widths} coordinates, "
                         f"{n} together")  # fmt: skip
    bounds, at = [], 0
    for k, w in zip(keys, widths):
        bounds.append((k, at, at + w))
        at += w
    parts, part_of = [], {}
    for key, a, c, e, driven in _runs(idx, n, bounds):
        pname = f"x{c}" if e == c + 1 else f"x{c}-{e - 1}"
        index = None if (c, e) == (a, a + widths[keys.index(key)]) else list(range(c - a, e - a))
        parts.append(Part(name=pname, key=key, kind="vector", index=index,
                          role="robot" if driven else "context"))  # fmt: skip
        for j in range(c, e):
            part_of[j] = pname
    drives: list[str] = []
    for c in idx.tolist():
        if c < 0:
            drives.append(NONE)
        elif not drives or drives[-1] != part_of[c]:
            drives.append(part_of[c])
    stop_at_end = gpi_params.pop("stop_at_end", True)
    params = GPIParams().replace(**gpi_params) if gpi_params else GPIParams()
    return TaskSpec(
        name=name,
        state=tuple(parts),
        action=ActionDecl(
            key=demos.info.get("action_key") or action_key or "action",
            kind=action_kind,
            drives=tuple(drives),
        ),  # fmt: skip
        metric_spec=metric or f"euclidean:0-{n - 1}",
        gpi=params,
        stop_at_end=stop_at_end,
    )


def fit_from_data(
    path: str | os.PathLike,
    *,
    spec: TaskSpec | None = None,
    format: str = "auto",
    episodes=None,
    extra_data=(),
    **flags,
) -> GPIController:
    """Read the dataset at `path` and fit GPI as `spec` declares (None: the declaration
    `spec_from_flags(path, **flags)` makes). Returns the GPI controller of one env."""
    if spec is None:
        spec = spec_from_flags(path, format=format, **flags)
    elif flags:
        raise ValueError(f"fit: {sorted(flags)} are the declaration's fields; change the "
                         "declaration (TaskSpec.replace) instead")  # fmt: skip
    return fit_declared(path, spec, format=format, episodes=episodes, extra_data=extra_data)
