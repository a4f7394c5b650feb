"""A StateMetric as the compiled kernels see it, and which backend can serve it."""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from gpi.metrics import StateMetric, compiled_kind, user_metric_names
from gpi.search.warmup import (
    compile_in_background,
    kernel_set_of,
    kernels_cached,
    wait_for_kernels,
)

__all__ = ["BACKENDS", "MetricProgram", "numba_available", "resolve_backend", "EUCLID", "ANGLE",
           "QUAT", "COSINE", "SLACK", "MIXED_COSINE_CUTS"]  # fmt: skip

BACKENDS = ("auto", "numpy", "brute", "blocks", "tree", "ann")

# Term kinds understood by the compiled kernels (`gpi.search.kernels`).
EUCLID, ANGLE, QUAT, COSINE = 0, 1, 2, 3
# A bound is trusted to this relative precision (rounding in the boxes' unwrapped
# angles and in the distance sums): a block is skipped only if bound·(1 − slack) > τ.
SLACK = 1e-9
# a cosine term beside other terms: pieces each segment is also cut into (see the
# solver in `gpi.search.kernels`)
MIXED_COSINE_CUTS = 8
# rows of `MetricProgram.arrays`: PI (int64) per coordinate slot, per term, header; PF
# (float64) per coordinate slot, per term
IDX, CKIND, FIRST, LAST, TKIND, TPTR, HEAD = range(7)
CPER, CINV, CW, TW, TPER = range(5)
_PI_ROWS, _PF_ROWS = 7, 5
# pull kinds of the action coordinates in the compiled composition
PULL_NONE, PULL_EUCLID, PULL_ANGLE, PULL_QUAT = 0, 1, 2, 3
# what each built-in class declares (`gpi.metrics.compiled_kind`) → its kernel kind
KERNEL_KINDS = {"euclidean": EUCLID, "angle": ANGLE, "axial_angle": ANGLE, "quaternion": QUAT,
                "cosine": COSINE}  # fmt: skip
_BOXED = ("euclidean", "angle", "axial_angle", "quaternion")
_announced: set[tuple[str, ...]] = set()
_announced_compile: list[bool] = []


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


# set by `compiled_answers` (evaluations) for their fits and workers: "auto" then waits
# for the compiled kernels instead of answering on the numpy path while they compile
AUTO_WAITS_ENV = "GPI_AUTO_WAITS"


@contextlib.contextmanager
def compiled_answers():
    """Within it, "auto" waits for the compiled kernels (`AUTO_WAITS_ENV`, inherited by
    the processes started inside): an evaluation's episodes are then the same on every
    machine, whether or not numba's cache held the kernels before it started."""
    before = os.environ.get(AUTO_WAITS_ENV)
    os.environ[AUTO_WAITS_ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(AUTO_WAITS_ENV, None)
        else:
            os.environ[AUTO_WAITS_ENV] = before


def resolve_backend(name: str, metric: StateMetric | None = None, dtype=None) -> str:
    """'auto' → 'blocks' with numba when the metric has box bounds (Euclidean, angle
    and quaternion terms), else 'brute' with numba, else 'numpy'; 'numpy' too while
    numba's cache lacks the kernels on this machine (they then compile in the
    background: `gpi.search.warmup`), except under an evaluation (`AUTO_WAITS_ENV`),
    which waits for them; unknown names raise."""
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
        compiled = "blocks" if metric is not None and has_box_bounds(metric) else "brute"
        kernel_set = kernel_set_of(compiled, dtype if dtype is not None else "float32")
        if not kernels_cached(kernel_set) and os.environ.get(AUTO_WAITS_ENV) == "1":
            # an evaluation: its answers are the compiled kernels' on every machine (the
            # numpy path's rounding differs, and a closed loop can end otherwise on it)
            wait_for_kernels(kernel_set)
            return compiled
        if not kernels_cached(kernel_set):
            # never a blocking compile: numpy answers now (the same, to rounding), the
            # kernels this policy would use compile once in the background for the
            # policies fitted after
            compile_in_background(kernel_set)
            if not _announced_compile and not os.environ.get("GPI_QUIET"):
                _announced_compile.append(True)
                print("gpi: the compiled search is not built on this machine yet: the numpy "
                      "path answers meanwhile, the kernels compile in the background "
                      "(`gpi warmup` waits for them)", file=sys.stderr)  # fmt: skip
            return "numpy"
        return compiled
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
    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The metric as every compiled kernel takes it: (PI int64, PF float64), rows
        named by the module's constants. Per coordinate slot c of the terms' index
        (columns 0..nc−1): IDX the state coordinate, CKIND its term's kind, FIRST /
        LAST whether it opens / closes its term; CPER, CINV, CW its term's period, 1 /
        period (angles) and weight. Per term t: TKIND, TPTR (its slots are TPTR[t] ..
        TPTR[t + 1]), TW, TPER. HEAD: nc, number of terms, and 1 when every term is
        Euclidean or angle (the kernels' flat loop)."""
        nc, nt = self.idx.size, self.kinds.size
        width = max(nc, nt + 1, 3)
        PI = np.zeros((_PI_ROWS, width), np.int64)
        PF = np.zeros((_PF_ROWS, width))
        PI[IDX, :nc] = self.idx
        PI[TKIND, :nt] = self.kinds
        PI[TPTR, : nt + 1] = self.ptr
        PF[TW, :nt] = self.weights
        PF[TPER, :nt] = self.periods
        for t in range(nt):
            c0, c1 = int(self.ptr[t]), int(self.ptr[t + 1])
            PI[CKIND, c0:c1] = self.kinds[t]
            PI[FIRST, c0], PI[LAST, c1 - 1] = 1, 1
            PF[CPER, c0:c1] = self.periods[t]
            PF[CINV, c0:c1] = 1.0 / self.periods[t] if self.kinds[t] == ANGLE else 0.0
            PF[CW, c0:c1] = self.weights[t]
        flat = bool(np.all((self.kinds == EUCLID) | (self.kinds == ANGLE)))
        PI[HEAD, :3] = (nc, nt, int(flat))
        return PI, PF

    @property
    def n_cuts(self) -> int:
        """The most cut points the solver finds on one segment (its scratch buffer)."""
        mixed = self.kinds.size > 1
        n = 0
        for t, kind in enumerate(self.kinds):
            if kind == ANGLE:
                n += int(self.ptr[t + 1] - self.ptr[t])
            elif kind == QUAT:
                n += 1
            elif kind == COSINE:
                n += MIXED_COSINE_CUTS if mixed else 1
        return n

    def compose_arrays(self, actuated, gain) -> tuple[np.ndarray, ...]:
        """What the compiled composition takes (its argument C): per state coordinate
        how it interpolates (kind, period, quaternion term), the quaternion terms'
        coordinates, and per action coordinate its pull (kind, coordinate, period,
        gain) and which quaternion terms are pulled. Later terms win where terms
        share a coordinate (as the numpy reference's per-term loop)."""
        actuated = np.asarray(actuated, np.int64)
        gain = np.ones(actuated.size) if gain is None else np.asarray(gain, np.float64)
        ckind = np.zeros(self.dim, np.int64)
        cperiod = np.zeros(self.dim)
        cterm = np.full(self.dim, -1, np.int64)
        qptr, qidx = [0], []
        angle, quat, robot = {}, {}, {}
        for t, kind in enumerate(self.kinds):
            cs = self.coords(t)
            if kind == QUAT:
                qidx += cs
                qptr.append(len(qidx))
            for f in cs:
                if kind == ANGLE:
                    angle[f] = float(self.periods[t])
                if kind == QUAT:
                    quat[f] = len(qptr) - 2
                if self.roles[t] == "robot":
                    robot[f] = {ANGLE: PULL_ANGLE, QUAT: PULL_QUAT}.get(int(kind), PULL_EUCLID)
        for f in range(self.dim):
            if f in quat:
                ckind[f], cterm[f] = QUAT, quat[f]
            elif f in angle:
                ckind[f], cperiod[f] = ANGLE, angle[f]
        m = actuated.size
        pkind = np.full(m, PULL_NONE, np.int64)  # no pull unless a robot term drives it
        pcoord = np.zeros(m, np.int64)
        pperiod = np.zeros(m)
        qpulled = np.zeros(len(qptr) - 1, np.bool_)
        for i, f in enumerate(actuated.tolist()):
            if f < 0 or gain[i] == 0 or f not in robot:
                continue
            pkind[i], pcoord[i] = robot[f], f
            if robot[f] == PULL_ANGLE:
                pperiod[i] = angle[f]
            if robot[f] == PULL_QUAT:
                qpulled[quat[f]] = True
        qidx = np.asarray(qidx, np.int64).reshape(1, -1)
        gain = np.ascontiguousarray(gain, np.float64)
        return (ckind, cperiod, cterm, np.asarray(qptr, np.int64), qidx,
                pkind, pcoord, pperiod, gain, qpulled)  # fmt: skip

    @property
    def fusable(self) -> bool:
        """Euclidean, angle and quaternion terms (box bounds, the compiled composition)."""
        return all(k in (EUCLID, ANGLE, QUAT) for k in self.kinds)
