"""The distance under a metric given as arrays: one term at a time, from a query to
a state, to a point on a segment."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.metrics import _EPS
from gpi.search.program import (
    ANGLE,
    CKIND,
    CPER,
    CW,
    EUCLID,
    FIRST,
    HEAD,
    IDX,
    LAST,
    QUAT,
    TKIND,
    TPER,
    TPTR,
    TW,
)

__all__ = ["between", "between_terms", "dist", "segdist", "seglen", "slerp_weights", "wrap"]


@njit(inline="always", cache=True, error_model="numpy")
def wrap(v, per):
    """np.mod(v + per/2, per) − per/2, bit for bit as numpy: fmod, then + per when < 0."""
    half = 0.5 * per
    v = v + half
    if v >= per:
        v = v - per if v < 2.0 * per else np.fmod(v, per)
    elif v < 0.0:
        if v < -per:
            v = np.fmod(v, per)
        if v < 0.0:
            v = v + per
    return v - half


@njit(inline="always", cache=True, error_model="numpy")
def between(U, u, V, v, PI, PF):
    """d(U[:, u], V[:, v]) under the metric (PI, PF), feature-major arrays, columns u, v."""
    if PI[HEAD, 2]:  # Euclidean and angle terms: one loop over the coordinates
        total = 0.0
        acc = 0.0
        started = False
        for c in range(PI[HEAD, 0]):
            f = PI[IDX, c]
            e = np.float64(U[f, u]) - np.float64(V[f, v])
            if PI[CKIND, c] == ANGLE:
                e = wrap(e, PF[CPER, c])
            acc = e * e if PI[FIRST, c] else acc + e * e
            if PI[LAST, c]:
                d = PF[CW, c] * np.sqrt(acc)
                total = total + d if started else d
                started = True
        return total
    return between_terms(U, u, V, v, PI, PF)


@njit(inline="always", cache=True, error_model="numpy")
def between_terms(U, u, V, v, PI, PF):
    """`between` term by term, for metrics with quaternion or cosine terms."""
    nt = PI[HEAD, 1]
    total = 0.0
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == EUCLID or kind == ANGLE:
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                e = np.float64(U[f, u]) - np.float64(V[f, v])
                if kind == ANGLE:
                    e = wrap(e, PF[TPER, t])
                acc = e * e if c == c0 else acc + e * e
            d = PF[TW, t] * np.sqrt(acc)
        else:
            dot = 0.0
            na = 0.0
            nb = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(U[f, u])
                b = np.float64(V[f, v])
                dot = a * b if c == c0 else dot + a * b
                na = a * a if c == c0 else na + a * a
                nb = b * b if c == c0 else nb + b * b
            if kind == QUAT:
                d = PF[TW, t] * (2.0 * np.arccos(min(abs(dot), 1.0)))
            else:
                d = PF[TW, t] * (1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), _EPS))
        total = d if t == 0 else total + d
    return total


@njit(inline="always", cache=True, error_model="numpy")
def dist(XT, b, F, j, PI, PF):
    """Query b to demo state j."""
    return between(XT, b, F, j, PI, PF)


@njit(cache=True, error_model="numpy")
def dist_call(XT, b, F, j, PI, PF):
    """`dist` as an ordinary call, for the sites off the leaf loops (a few per query
    or per visited block): typed once, not again at each site."""
    return between(XT, b, F, j, PI, PF)


@njit(cache=True, error_model="numpy")
def seglen(F, j, PI, PF):
    """Demo state j to state j + 1."""
    return between(F, j, F, j + 1, PI, PF)


@njit(cache=True, error_model="numpy")
def slerp_weights(F, j0, j1, c0, c1, coords, row, s):
    """(wa, wb, sign of b) of the slerp from state j0 to j1 at s over the coordinates
    coords[row, c0:c1], as Quaternion.interpolate (b sign-aligned; linear where the arc
    is tiny)."""
    qd = 0.0
    for c in range(c0, c1):
        f = coords[row, c]
        p = np.float64(F[f, j0]) * np.float64(F[f, j1])
        qd = p if c == c0 else qd + p
    qs = -1.0 if qd < 0 else 1.0
    qh = np.arccos(min(abs(qd), 1.0))
    qn = np.sin(qh)
    if qn < 1e-9:
        return 1.0 - s, s, qs
    return np.sin((1.0 - s) * qh) / qn, np.sin(s * qh) / qn, qs


@njit(cache=True, error_model="numpy")
def segdist(XT, b, F, j, s, PI, PF):
    """Query b to the point at fraction s of segment (j, j + 1), along each term's geodesic."""
    nt = PI[HEAD, 1]
    total = 0.0
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == EUCLID or kind == ANGLE:
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                z = np.float64(F[f, j + 1])
                if kind == EUCLID:
                    e = XT[f, b] - (a + s * (z - a))
                else:
                    per = PF[TPER, t]
                    e = wrap(XT[f, b] - (a - s * wrap(a - z, per)), per)
                acc = e * e if c == c0 else acc + e * e
            d = PF[TW, t] * np.sqrt(acc)
        else:
            if kind == QUAT:
                wa, wb, qs = slerp_weights(F, j, j + 1, c0, c1, PI, IDX, s)
            dot = 0.0
            na = 0.0
            nb = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                z = np.float64(F[f, j + 1])
                if kind == QUAT:
                    v = wa * a + wb * qs * z
                else:
                    v = a + s * (z - a)
                q = XT[f, b]
                dot = q * v if c == c0 else dot + q * v
                na = q * q if c == c0 else na + q * q
                nb = v * v if c == c0 else nb + v * v
            if kind == QUAT:
                d = PF[TW, t] * (2.0 * np.arccos(min(abs(dot), 1.0)))
            else:
                d = PF[TW, t] * (1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), _EPS))
        total = d if t == 0 else total + d
    return total
