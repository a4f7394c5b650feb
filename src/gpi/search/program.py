"""A StateMetric as the compiled kernels see it, and which backend can serve it."""

from __future__ import annotations

import os
import sys

import numpy as np

from gpi.metrics import StateMetric, compiled_kind, user_metric_names

__all__ = ["BACKENDS", "MetricProgram", "numba_available", "resolve_backend", "EUCLID", "ANGLE",
           "QUAT", "COSINE"]  # fmt: skip

BACKENDS = ("auto", "numpy", "brute", "blocks", "tree", "ann")

# Term kinds understood by the generated kernels.
EUCLID, ANGLE, QUAT, COSINE = 0, 1, 2, 3
# what each built-in class declares (`gpi.metrics.compiled_kind`) → its kernel kind
KERNEL_KINDS = {"euclidean": EUCLID, "angle": ANGLE, "axial_angle": ANGLE, "quaternion": QUAT,
                "cosine": COSINE}  # fmt: skip
_BOXED = ("euclidean", "angle", "axial_angle", "quaternion")
_announced: set[tuple[str, ...]] = set()


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def has_box_bounds(metric: StateMetric) -> bool:
    """Euclidean, angle and quaternion terms: what "blocks" can bound (a quaternion
    term by the largest |⟨q, b⟩| over a box that holds its states' and arcs' values)."""
    return all(compiled_kind(t.metric) in _BOXED for t in metric.terms)


def resolve_backend(name: str, metric: StateMetric | None = None) -> str:
    """'auto' → 'blocks' with numba when the metric has box bounds (Euclidean, angle
    and quaternion terms), else 'brute' with numba, else 'numpy'; unknown names raise."""
    if name not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {name!r}")
    user = user_metric_names(metric) if metric is not None else []
    if user and name == "auto":
        # the compiled kernels know the built-in distances only; a user's metric (or a
        # subclass overriding `distance`) is evaluated by its own Python code
        if tuple(user) not in _announced and not os.environ.get("GPI_QUIET"):
            _announced.add(tuple(user))
            print(f"gpi: {', '.join(user)} is not a built-in metric: searching with the numpy "
                  "backend", file=sys.stderr)  # fmt: skip
        return "numpy"
    if user and name != "numpy":
        raise ValueError(
            f"backend {name!r}: compiles or bounds gpi's built-in metrics only, and "
            f"{', '.join(user)} is not one (a subclass may change the distance); use "
            "backend 'numpy' (what 'auto' picks for it)"
        )
    if name == "auto":
        if not numba_available():
            return "numpy"
        if metric is not None and has_box_bounds(metric):
            return "blocks"
        return "brute"
    if name in ("brute", "blocks") and not numba_available():
        raise ValueError(f"backend: {name!r} needs numba; pip install 'gpi-imitation[fast]'")
    if name == "blocks" and metric is not None and not has_box_bounds(metric):
        kinds = sorted({t.metric.kind for t in metric.terms})
        raise ValueError(
            f"backend 'blocks': needs Euclidean, angle and quaternion terms (box bounds), the "
            f"metric has {kinds}; use 'brute' or 'numpy'"
        )
    if name == "ann":
        try:
            import hnswlib  # noqa: F401
        except ImportError:
            raise ValueError(
                "backend: 'ann' needs hnswlib; pip install 'gpi-imitation[fast]'"
            ) from None
    return name


class MetricProgram:
    """A StateMetric flattened into per-term arrays: kind, weight, period, and the
    coordinates of term t, `idx[ptr[t]:ptr[t + 1]]`."""

    def __init__(self, metric: StateMetric):
        kinds, weights, periods, ptr, idx = [], [], [], [0], []
        for t in metric.terms:
            m = t.metric
            kind = KERNEL_KINDS.get(compiled_kind(m))
            if kind is None:
                raise ValueError(f"compiled search: no kernel for metric {m!r}")
            kinds.append(kind)
            periods.append(m.period if kind == ANGLE else 0.0)
            weights.append(t.weight)
            idx.extend(t.index)
            ptr.append(len(idx))
        self.kinds = np.asarray(kinds, np.int64)
        self.weights = np.asarray(weights, np.float64)
        self.periods = np.asarray(periods, np.float64)
        self.ptr = np.asarray(ptr, np.int64)
        self.idx = np.asarray(idx, np.int64)
        self.roles = [t.role for t in metric.terms]
        self.dim = int(metric.dim)

    def coords(self, t: int) -> list[int]:
        return [int(i) for i in self.idx[self.ptr[t] : self.ptr[t + 1]]]

    @property
    def key(self) -> tuple:
        """Identifies the generated kernels (same metric → same compiled code)."""
        return (
            tuple(self.kinds),
            tuple(self.weights),
            tuple(self.periods),
            tuple(self.ptr),
            tuple(self.idx),
        )

    @property
    def fusable(self) -> bool:
        """Euclidean, angle and quaternion terms (box bounds, the compiled composition)."""
        return all(k in (EUCLID, ANGLE, QUAT) for k in self.kinds)
