"""Flows and their composition: λ schedules and the softmax over demos.

The local policy of demo i at query x is

    π_i(x) = λ1(d_i)·u_i(κ)  +  λ2(d_i)·a_i(κ),     a_i(κ) = x'_κ − x'

with u_i(κ) the demo's tangent action at its nearest point κ (progression)
and a_i(κ) the pull onto the curve in the actuated coordinates (attraction).
a = x'_κ − x' is −∇(½ d_rob²) = d·(−∇d): the paper's unit-gradient
attraction −∇d scaled by the distance, so that in discrete time λ2 is the
fraction of the gap closed per step and `x ← x + π(x)` is stable for
0 < λ2 < 2. The paper's continuous-time λ2 equals this λ2 times d.

The global policy is π(x) = Σ_{i∈top-K} w_i π_i(x), w = softmax(−β d).

λ1 and λ2 are schedules of the per-demo distance d_i (in the policy's
distance unit). They are named types with plain parameters, so a policy
saves them as JSON and never needs pickle.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Constant", "Exponential", "Schedule", "as_schedule", "softmax_weights"]


class Schedule:
    """λ(d): a non-negative weight as a function of the demo's distance."""

    kind = ""

    def __call__(self, d: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def to_dict(self) -> dict:
        raise NotImplementedError

    def __eq__(self, other) -> bool:
        return isinstance(other, Schedule) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))


def _check_weight(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number >= 0, got {value!r}") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    return v


class Constant(Schedule):
    """λ(d) = value."""

    kind = "constant"

    def __init__(self, value: float, name: str = "value"):
        self.value = _check_weight(value, name)

    def __call__(self, d):
        return np.full(np.shape(d), self.value)

    def to_dict(self):
        return {"type": self.kind, "value": self.value}

    def __repr__(self):
        return f"Constant({self.value:g})"


class Exponential(Schedule):
    """λ(d) = far + (near − far)·exp(−d / scale).

    `near` at the demo, `far` far from it. Progression usually goes
    near=1 → far=0, attraction near=small → far=1: attraction dominates
    far away and progression near, as the paper asks.
    """

    kind = "exponential"

    def __init__(self, near: float, far: float, scale: float, name: str = "schedule"):
        self.near = _check_weight(near, f"{name}.near")
        self.far = _check_weight(far, f"{name}.far")
        s = _check_weight(scale, f"{name}.scale")
        if s == 0:
            raise ValueError(f"{name}.scale: expected > 0, got {scale!r}")
        self.scale = s

    def __call__(self, d):
        return self.far + (self.near - self.far) * np.exp(-np.asarray(d, float) / self.scale)

    def to_dict(self):
        return {"type": self.kind, "near": self.near, "far": self.far, "scale": self.scale}

    def __repr__(self):
        return f"Exponential(near={self.near:g}, far={self.far:g}, scale={self.scale:g})"


_SCHEDULES = {"constant": Constant, "exponential": Exponential}


def as_schedule(value, name: str) -> Schedule:
    """A number, a Schedule, or a schedule's `to_dict()` → Schedule (errors name `name`)."""
    if isinstance(value, Schedule):
        return value
    if isinstance(value, dict):
        params = dict(value)
        kind = params.pop("type", None)
        if kind not in _SCHEDULES:
            raise ValueError(f"{name}: unknown schedule type {kind!r}; known: {sorted(_SCHEDULES)}")
        try:
            return _SCHEDULES[kind](**params, name=name)
        except TypeError as exc:
            raise ValueError(f"{name}: bad parameters for a {kind} schedule ({exc})") from None
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected a number >= 0 or a Schedule, got {value!r}")
    return Constant(value, name=name)


def softmax_weights(distance: np.ndarray, beta: float) -> np.ndarray:
    """w = softmax(−β d) along the last axis; +inf distances get weight 0."""
    d = np.asarray(distance, float)
    finite = np.isfinite(d)
    shift = np.min(np.where(finite, d, np.inf), axis=-1, keepdims=True)
    shift = np.where(np.isfinite(shift), shift, 0.0)
    e = np.where(finite, np.exp(-beta * (d - shift)), 0.0)
    return e / np.sum(e, axis=-1, keepdims=True)


def schedule_params(schedule: Schedule) -> np.ndarray:
    """[kind, a, b, c] for the compiled composition: constant (value) or
    exponential (near, far, scale)."""
    if isinstance(schedule, Exponential):
        return np.array([1.0, schedule.near, schedule.far, schedule.scale])
    if isinstance(schedule, Constant):
        return np.array([0.0, schedule.value, 0.0, 1.0])
    raise ValueError(f"no compiled form for schedule {schedule!r}")


_compose_cache: dict = {}


def compose_kernel(metric, actuated: np.ndarray, gain: np.ndarray | None = None):
    """The local flows and their composition for B queries, generated for this
    metric (numba): the compiled twin of `GPIPolicy.flows` + `_compose`.

    kernel(X (B, n), demo, flat, dist (B, K), F (n, N), A (N, m) actions, ends,
    stop_at_end, unit, beta, l1, l2 (schedule_params), weight (B, K), point
    (B, K, n), progression, attraction (B, K, m), action (B, m)). Points
    interpolate each coordinate along its term's geodesic (linear, or
    a − s·wrap(a − b) on angles), the pull is gain·(p − x) (−gain·wrap(x − p) on
    angles) on robot coordinates, zero elsewhere and where an action coordinate
    drives no observed one (index −1). None when a term is neither Euclidean
    nor an angle.
    """
    from gpi.metrics import Angle, Euclidean
    from gpi.search import _wrap_lines

    gain = np.ones(len(actuated)) if gain is None else np.asarray(gain, dtype=np.float64)
    key = (repr(metric.to_dict()), tuple(int(a) for a in actuated), tuple(gain.tolist()))
    if key in _compose_cache:
        return _compose_cache[key]
    angle: dict[int, float] = {}
    robot: dict[int, str] = {}
    for t in metric.terms:
        if not isinstance(t.metric, (Euclidean, Angle)):
            _compose_cache[key] = None
            return None
        for i in t.index:
            if isinstance(t.metric, Angle):
                angle[i] = t.metric.period
            if t.role == "robot":
                robot[i] = "angle" if isinstance(t.metric, Angle) else "euclidean"
    import numba

    ind = " " * 12
    lines = []
    for f in range(metric.dim):
        a, b = f"np.float64(F[{f}, j0])", f"np.float64(F[{f}, j1])"
        if f in angle:
            lines += _wrap_lines(f"w{f}", f"{a} - {b}", angle[f], ind)
            lines.append(f"{ind}p{f} = {a} - s * w{f}")
        else:
            lines.append(f"{ind}p{f} = {a} + s * ({b} - {a})")
        lines.append(f"{ind}point[b, k, {f}] = p{f}")
    pulls = []
    for a_i, f in enumerate(int(v) for v in actuated):
        kind = robot.get(f) if f >= 0 and gain[a_i] != 0 else None
        g = repr(float(gain[a_i]))  # pull in state units -> action units
        if kind == "euclidean":
            pulls.append(f"{ind}pull{a_i} = {g} * (p{f} - X[b, {f}])")
        elif kind == "angle":
            pulls += _wrap_lines(f"v{a_i}", f"X[b, {f}] - p{f}", angle[f], ind)
            pulls.append(f"{ind}pull{a_i} = -{g} * v{a_i}")
        else:
            pulls.append(f"{ind}pull{a_i} = 0.0")
    prog_attr = []
    for a_i in range(len(actuated)):
        prog_attr += [
            f"{ind}prog[b, k, {a_i}] = lam1 * ((1.0 - s) * t0 * A[j0, {a_i}]"
            f" + s * t1 * A[j1, {a_i}])",
            f"{ind}attr[b, k, {a_i}] = lam2 * pull{a_i}",
        ]
    src = f"""
def sched(p, du):
    if p[0] == 0.0:
        return p[1]
    return p[2] + (p[1] - p[2]) * np.exp(-du / p[3])


def compose(X, demo, flat, dist, F, A, ends, stop_at_end, unit, beta, l1, l2,
            weight, point, prog, attr, action):
    B, K = demo.shape
    N = F.shape[1]
    m = A.shape[1]
    for b in range(B):
        # w = softmax(−β d/unit); +inf distances get weight 0
        shift = np.inf
        for k in range(K):
            du = dist[b, k] / unit
            if np.isfinite(du) and du < shift:
                shift = du
        if not np.isfinite(shift):
            shift = 0.0
        total = 0.0
        for k in range(K):
            du = dist[b, k] / unit
            w = np.exp(-beta * (du - shift)) if np.isfinite(du) else 0.0
            weight[b, k] = w
            total += w
        for k in range(K):
            weight[b, k] = weight[b, k] / total
        for k in range(K):
            fl = flat[b, k]
            j0 = int(np.floor(fl))
            s = fl - j0
            j1 = min(j0 + 1, N - 1) if s > 0 else j0
            e = demo[b, k]
            # the demo's tangent is zero at its last state when it stops there
            t0 = 0.0 if stop_at_end and j0 == ends[e] - 1 else 1.0
            t1 = 0.0 if stop_at_end and j1 == ends[e] - 1 else 1.0
{chr(10).join(lines)}
            du = dist[b, k] / unit
            lam1 = sched(l1, du)
            lam2 = sched(l2, du)
{chr(10).join(pulls)}
{chr(10).join(prog_attr)}
        for a in range(m):
            acc = 0.0
            for k in range(K):
                acc += weight[b, k] * (prog[b, k, a] + attr[b, k, a])
            action[b, a] = acc
"""
    scope = {"np": np}
    exec(compile(src, "<gpi compose kernel>", "exec"), scope)
    scope["sched"] = numba.njit(inline="always")(scope["sched"])
    fn = numba.njit(nogil=True)(scope["compose"])
    _compose_cache[key] = fn
    return fn
