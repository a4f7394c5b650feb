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

__all__ = [
    "Constant",
    "Exponential",
    "Schedule",
    "as_schedule",
    "softmax_weights",
    "inverse_distance_weights",
    "demo_weights",
    "compose",
    "mode_weights",
    "COMPOSITIONS",
    "WEIGHTINGS",
]

# how the K nearest demos' flows are weighted, by their distance d (in distance units):
# "softmax" w ∝ exp(−β d) (the paper's text); "inverse-distance" w ∝ 1/(d + ε) (the
# authors' released code, which has no temperature: β is not used). The code is the
# compiled kernels' (`gpi.search.kernels.compose`)
WEIGHTINGS = {"softmax": 0, "inverse-distance": 1}
INVERSE_DISTANCE_EPS = 1e-6  # in distance units: a query on a demo state takes it whole
# how the weighted flows are combined: "average" Σ_K w π_i (the paper's composition),
# or "mode" the same within the heaviest group of demos whose progressions agree
# (`mode_weights`): demos that push different ways are not averaged
COMPOSITIONS = ("average", "mode")


def schedule_value(p, du):
    """λ(du) for the parameters p = [code, a, b, c] of a schedule (`Schedule.params`):
    the one definition of every schedule, plain arithmetic that numpy evaluates on
    arrays (the reference) and numba compiles for the kernels (`gpi.search.kernels`).
    A new schedule adds its code here and a class below, nothing else."""
    if p[0] == 0.0:  # Constant(a)
        return p[1]
    # Exponential(near=a, far=b, scale=c)
    return p[2] + (p[1] - p[2]) * np.exp(-du / p[3])


class Schedule:
    """λ(d): a non-negative weight as a function of the demo's distance."""

    kind = ""

    @property
    def params(self) -> np.ndarray:
        """[code, a, b, c] as `schedule_value` reads them."""
        raise NotImplementedError

    def __call__(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, float)
        return np.broadcast_to(schedule_value(self.params, d), d.shape).astype(float)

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

    @property
    def params(self):
        return np.array([0.0, self.value, 0.0, 1.0])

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

    @property
    def params(self):
        return np.array([1.0, self.near, self.far, self.scale])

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


def inverse_distance_weights(distance: np.ndarray) -> np.ndarray:
    """w ∝ 1/(d + ε) along the last axis (ε = INVERSE_DISTANCE_EPS); +inf distances get
    weight 0."""
    d = np.asarray(distance, float)
    finite = np.isfinite(d)
    e = np.where(finite, 1.0 / (np.where(finite, d, 0.0) + INVERSE_DISTANCE_EPS), 0.0)
    return e / np.sum(e, axis=-1, keepdims=True)


def compose(weight: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Σ_k w_k · flow_k: the K demos' flows (..., K, *m) composed with their weights
    (..., K), the one composition every part of gpi uses (the policy's action, the
    runtime's horizon steps, the task adapters' pulls in their own frames). An
    explicit sum over K (not einsum, whose kernels pick their summation order by
    shape): one query gives the same bits alone or in a batch."""
    w = np.asarray(weight, np.float64)
    f = np.asarray(flow, np.float64)
    k_axis = w.ndim - 1  # K, in the flows' shape
    return np.sum(w.reshape(w.shape + (1,) * (f.ndim - w.ndim)) * f, axis=k_axis)


def mode_weights(weight: np.ndarray, progression: np.ndarray, agreement: float) -> np.ndarray:
    """Mode-seeking weights (..., K) from the K demos' weights (..., K) and their
    progressions (..., K, m).

    Two demos *agree* when the cosine between their progressions is at least
    `agreement`; the modes are the groups of demos linked by agreement (connected
    components). The heaviest mode (the largest sum of weights; on a tie, the one
    holding the heaviest demo) keeps its weights, renormalised; the others get 0.
    A demo with no progression (at its end, or standing still) pulls only: it joins
    the chosen mode, links none and weighs in no choice. A query between two demos
    that split follows one of them, never their average (the multimodality the paper
    claims); demos that agree are averaged as before."""
    w = np.asarray(weight, np.float64)
    P = np.asarray(progression, np.float64)
    norm = np.sqrt(np.sum(P * P, axis=-1))
    top = np.max(norm, axis=-1, keepdims=True)
    moving = (norm > 1e-9 * top) & (w > 0)
    unit = P / np.where(norm > 0, norm, 1.0)[..., None]
    cos = np.sum(unit[..., :, None, :] * unit[..., None, :, :], axis=-1)
    link = (cos >= agreement) & moving[..., :, None] & moving[..., None, :]
    K = w.shape[-1]
    reach = link | np.eye(K, dtype=bool)
    for _ in range(max(0, K - 2).bit_length() + 1):  # transitive closure by squaring
        reach = np.any(reach[..., :, :, None] & reach[..., None, :, :], axis=-2)
    mass = np.sum(np.where(reach & moving[..., None, :], w[..., None, :], 0.0), axis=-1)
    mass = np.where(moving, mass, -1.0)
    # the heaviest mode; on a tie, the one holding the heaviest demo
    order = mass + 1e-12 * w
    best = np.argmax(order, axis=-1)
    chosen = np.take_along_axis(reach, best[..., None, None], axis=-2)[..., 0, :]
    keep = (chosen & moving) | ~moving
    keep = np.where(np.any(moving, axis=-1, keepdims=True), keep, True)
    out = np.where(keep, w, 0.0)
    return out / np.sum(out, axis=-1, keepdims=True)


def demo_weights(distance: np.ndarray, beta: float, weighting: str = "softmax") -> np.ndarray:
    """The composition's weights of the K nearest demos (`WEIGHTINGS`)."""
    if weighting == "inverse-distance":
        return inverse_distance_weights(distance)
    return softmax_weights(distance, beta)


def schedule_params(schedule: Schedule) -> np.ndarray:
    """[code, a, b, c] for the compiled composition (see `schedule_value`)."""
    try:
        return np.asarray(schedule.params, np.float64)
    except NotImplementedError:
        raise ValueError(f"no compiled form for schedule {schedule!r}") from None
