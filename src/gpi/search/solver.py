"""The curve projection in numpy: the nearest point of each segment to a query.

The reference twin of the compiled solver (`gpi.search.kernels`, whose
docstring says why the cuts make golden-section search exact): closed form
for one Euclidean term; else the segment is cut where a term stops being
convex (an angle's antipode, a quaternion term's zero, a cosine term's
critical point) and golden-section search runs on every piece.

The closed form and the cuts are chosen by the metric's exact class
(`compiled_kind`), as the compiled path does: a user's subclass may change
`distance` (an L1 `class Manhattan(Euclidean)`), so it gets golden-section
search on its own distance, with no cut it did not declare.
"""

from __future__ import annotations

import numpy as np

from gpi.metrics import StateMetric, compiled_kind
from gpi.search.program import MIXED_COSINE_CUTS

__all__ = ["solve_segments", "cut_points"]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def cut_points(metric: StateMetric, x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S, C) the fractions s ∈ (0, 1) where a term of d(x, p(s)) may stop being
    convex along each segment [a, b]; 1.0 where there is none."""
    cuts = []
    mixed = len(metric.terms) > 1
    for t, idx in zip(metric.terms, metric._idx):
        m = t.metric
        xa, aa, bb = x[idx], a[:, idx], b[:, idx]
        kind = compiled_kind(m)  # the exact class: a subclass's distance may differ
        if kind in ("angle", "axial_angle"):  # the antipode at half a period
            w = m.wrap(aa - bb)
            r = m.wrap(xa - aa)
            half = 0.5 * m.period
            with np.errstate(divide="ignore", invalid="ignore"):
                k = np.where(w > 0, (half - r) / w, np.where(w < 0, (-half - r) / w, 2.0))
            cuts += list(k.T)
        elif kind == "quaternion":
            dot = np.sum(aa * bb, axis=1)
            sign = np.where(dot < 0, -1.0, 1.0)
            th = np.arccos(np.minimum(np.abs(dot), 1.0))
            al = aa @ xa
            be = sign * (bb @ xa)
            with np.errstate(divide="ignore", invalid="ignore"):
                lin = np.where(al != be, al / (al - be), 2.0)
                u = np.arctan2(-al * np.sin(th), be - al * np.cos(th))
                u = np.where(u <= 0, u + np.pi, u)
                cuts.append(np.where(np.sin(th) < 1e-9, lin, u / th))
        elif kind == "cosine":
            v = bb - aa
            al, be = aa @ xa, v @ xa
            ga, de, ep = np.sum(aa * aa, 1), np.sum(aa * v, 1), np.sum(v * v, 1)
            den = be * de - al * ep
            with np.errstate(divide="ignore", invalid="ignore"):
                cuts.append(np.where(den != 0, (al * de - be * ga) / den, 2.0))
            if mixed:
                cuts += [
                    np.full(len(a), i / MIXED_COSINE_CUTS) for i in range(1, MIXED_COSINE_CUTS)
                ]
    if not cuts:
        return np.ones((len(a), 0))
    k = np.stack(cuts, axis=1)
    return np.where((k > 0) & (k < 1), k, 1.0)


def solve_segments(metric: StateMetric, x: np.ndarray, a: np.ndarray, b: np.ndarray):
    """argmin over s ∈ [0, 1] of d(x, interp(a, b, s)) for segments (a, b) (S, n):
    (s (S,), distance (S,))."""
    if len(metric.terms) == 1 and compiled_kind(metric.terms[0].metric) == "euclidean":
        idx = np.asarray(metric.terms[0].index)
        v = b[:, idx] - a[:, idx]
        vv = np.sum(v * v, axis=1)
        w = x[idx] - a[:, idx]
        s = np.clip(np.divide(np.sum(w * v, axis=1), vv, out=np.zeros_like(vv), where=vv > 0), 0, 1)
        return s, metric.distance(x, metric.interpolate(a, b, s))
    S = len(a)
    cuts = np.sort(cut_points(metric, x, a, b), axis=1)
    edges = np.concatenate([np.zeros((S, 1)), cuts, np.ones((S, 1))], axis=1)
    P = edges.shape[1] - 1
    lo, hi = edges[:, :-1].ravel(), edges[:, 1:].ravel()  # pieces, segment-major
    rep = np.repeat(np.arange(S), P)
    A, Bm = a[rep], b[rep]
    f = lambda s: metric.distance(x, metric.interpolate(A, Bm, s))
    a0, z0 = lo.copy(), hi.copy()
    c, e = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    fc, fe = f(c), f(e)
    for _ in range(40):  # the bracket shrinks by 0.618 per pass: 4e-9 after 40
        left = fc < fe
        # left: [lo, e] keeps c as its upper point; right: [c, hi] keeps e as its lower
        hi, lo = np.where(left, e, hi), np.where(left, lo, c)
        c, e = (
            np.where(left, hi - _GOLDEN * (hi - lo), e),
            np.where(left, c, lo + _GOLDEN * (hi - lo)),
        )
        new = f(np.where(left, c, e))  # one new point per piece
        fc, fe = np.where(left, new, fe), np.where(left, fc, new)
    mid = 0.5 * (lo + hi)
    cands = np.stack([mid, a0, z0])
    vals = np.stack([f(mid), f(a0), f(z0)])
    pick = np.argmin(vals, axis=0)  # ties: the middle, then the lower end
    cols = np.arange(S * P)
    s_piece, d_piece = cands[pick, cols].reshape(S, P), vals[pick, cols].reshape(S, P)
    best = np.argmin(d_piece, axis=1)  # ties: the first piece
    rows = np.arange(S)
    return s_piece[rows, best], d_piece[rows, best]
