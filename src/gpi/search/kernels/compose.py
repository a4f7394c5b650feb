"""The composition of the flows at the search's answer, and the search and the
composition in one call."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.flows import INVERSE_DISTANCE_EPS, schedule_value
from gpi.search.kernels.blocks import search
from gpi.search.kernels.distance import slerp_weights, wrap
from gpi.search.program import ANGLE, PULL_ANGLE, PULL_EUCLID, PULL_QUAT, QUAT

__all__ = ["act", "compose", "query", "schedule"]


# λ(du): the schedules' one definition (`gpi.flows.schedule_value`), compiled
schedule = njit(inline="always", cache=True, error_model="numpy")(schedule_value)


@njit(cache=True, error_model="numpy")
def _weights(dist_, b, K, unit, beta, weighting, weight):
    """Row b's weights over its K slots: softmax(−β d/unit) (or inverse distance);
    +inf distances (and empty slots) get weight 0."""
    shift = np.inf
    for k in range(K):
        du = dist_[b, k] / unit
        if np.isfinite(du) and du < shift:
            shift = du
    if not np.isfinite(shift):
        shift = 0.0
    total = 0.0
    for k in range(K):
        du = dist_[b, k] / unit
        if not np.isfinite(du):
            w = 0.0
        elif weighting == 1:
            w = 1.0 / (du + INVERSE_DISTANCE_EPS)
        else:
            w = np.exp(-beta * (du - shift))
        weight[b, k] = w
        total += w
    for k in range(K):
        weight[b, k] = weight[b, k] / total


@njit(cache=True, error_model="numpy")
def _slot_flows(X, b, k, demo, flat, dist_, F, A, ends, stop_at_end, unit, l1, l2, weight,
                point, prog, attr, C, wa, wb, qs, qr, qm, qg, qc, qv, pull):  # fmt: skip
    """Slot k of row b: the demo's point, its progression λ1·u and attraction λ2·pull
    (an empty slot: weight 0, no flows)."""
    ckind, cperiod, cterm, qptr, qidx, pkind, pcoord, pperiod, gain, qpulled = C
    N = F.shape[1]
    n = F.shape[0]
    m = A.shape[1]
    nq = qptr.size - 1
    if demo[b, k] < 0:
        weight[b, k] = 0.0
        for c in range(point.shape[2]):
            point[b, k, c] = np.nan
        for c in range(m):
            prog[b, k, c] = 0.0
            attr[b, k, c] = 0.0
        return
    fl = flat[b, k]
    j0 = int(np.floor(fl))
    s = fl - j0
    j1 = min(j0 + 1, N - 1) if s > 0 else j0
    e = demo[b, k]
    # the demo's tangent is zero at its last state when it stops there
    t0 = 0.0 if stop_at_end and j0 == ends[e] - 1 else 1.0
    t1 = 0.0 if stop_at_end and j1 == ends[e] - 1 else 1.0
    for q in range(nq):  # quaternion terms: slerp with sign alignment
        wa[q], wb[q], qs[q] = slerp_weights(F, j0, j1, qptr[q], qptr[q + 1], qidx, 0, s)
    for f in range(n):
        a = np.float64(F[f, j0])
        z = np.float64(F[f, j1])
        if ckind[f] == QUAT:
            q = cterm[f]
            p = wa[q] * a + wb[q] * (qs[q] * z)
        elif ckind[f] == ANGLE:
            p = a - s * wrap(a - z, cperiod[f])
        else:
            p = a + s * (z - a)
        point[b, k, f] = p
    # quaternion terms an action drives: the log map from x toward p
    for q in range(nq):
        if not qpulled[q]:
            continue
        c0, c1 = qptr[q], qptr[q + 1]
        dot = 0.0
        for c in range(c0, c1):
            f = qidx[0, c]
            dot = X[b, f] * point[b, k, f] if c == c0 else dot + X[b, f] * point[b, k, f]
        qg[q] = -1.0 if dot < 0 else 1.0
        qc[q] = min(abs(dot), 1.0)
        acc = 0.0
        for c in range(c0, c1):
            f = qidx[0, c]
            qv[f] = qg[q] * point[b, k, f] - qc[q] * X[b, f]
            acc = qv[f] ** 2 if c == c0 else acc + qv[f] ** 2
        qm[q] = np.sqrt(acc)
        qr[q] = np.arccos(qc[q])
    du = dist_[b, k] / unit
    lam1 = schedule(l1, du)
    lam2 = schedule(l2, du)
    for i in range(m):
        f = pcoord[i]
        kind = pkind[i]
        g = gain[i]  # pull in state units -> action units
        if kind == PULL_QUAT:
            q = cterm[f]
            pull[i] = (qr[q] * qv[f] / qm[q] if qm[q] > 1e-12 else 0.0) * g
        elif kind == PULL_EUCLID:
            pull[i] = g * (point[b, k, f] - X[b, f])
        elif kind == PULL_ANGLE:
            pull[i] = -g * wrap(X[b, f] - point[b, k, f], pperiod[i])
        else:
            pull[i] = 0.0
    for i in range(m):
        prog[b, k, i] = lam1 * ((1.0 - s) * t0 * A[j0, i] + s * t1 * A[j1, i])
        attr[b, k, i] = lam2 * pull[i]


@njit(nogil=True, cache=True, error_model="numpy")
def compose(X, demo, flat, dist_, F, A, ends, stop_at_end, unit, beta, weighting, l1, l2,
            weight, point, prog, attr, action, C):  # fmt: skip
    """The compiled twin of `GPIPolicy.flows` and its weighted sum, into the outputs.

    Points interpolate each coordinate along its term's geodesic (linear; a −
    s·wrap(a − b) on angles; slerp on quaternions); the pull is gain·(p − x)
    (−gain·wrap(x − p) on angles, the log map on quaternions) on robot
    coordinates, zero elsewhere and where an action coordinate drives no observed
    one. Slots with demo −1 (fewer demos allowed than K) get weight 0 and zero
    flows. `weighting`: 0 softmax(−β d/unit), 1 inverse distance ∝ 1/(d/unit + ε)
    (`gpi.flows.WEIGHTINGS`). C is `MetricProgram.compose_arrays`. Per row: the
    weights (`_weights`), each slot's flows (`_slot_flows`), their weighted sum."""
    qptr = C[3]
    B, K = demo.shape
    n = F.shape[0]
    m = A.shape[1]
    nq = qptr.size - 1
    wa = np.empty(max(nq, 1))
    wb = np.empty(max(nq, 1))
    qs = np.empty(max(nq, 1))
    qr = np.empty(max(nq, 1))
    qm = np.empty(max(nq, 1))
    qg = np.empty(max(nq, 1))
    qc = np.empty(max(nq, 1))
    qv = np.empty(n)
    pull = np.empty(m)
    for b in range(B):
        _weights(dist_, b, K, unit, beta, weighting, weight)
        for k in range(K):
            _slot_flows(X, b, k, demo, flat, dist_, F, A, ends, stop_at_end, unit, l1, l2,
                        weight, point, prog, attr, C, wa, wb, qs, qr, qm, qg, qc, qv,
                        pull)  # fmt: skip
        for i in range(m):
            acc = 0.0
            for k in range(K):
                acc += weight[b, k] * (prog[b, k, i] + attr[b, k, i])
            action[b, i] = acc


@njit(nogil=True, cache=True, error_model="numpy")
def act(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, K, curve, A, stop_at_end,
        unit, beta, weighting, l1, l2, PI, PF, n_cuts, C, order):  # fmt: skip
    """`query` for unrestricted rows, the action alone: (action, status); what else
    `query` computes stays inside (boxing its arrays would cost more than the rest of a
    single query's Python)."""
    none = np.zeros((0, 0), np.bool_)
    out = query(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, none, none,
                np.zeros((0, 0), np.int64), K, curve, A, stop_at_end, unit, beta, weighting,
                l1, l2, PI, PF, n_cuts, C, order)  # fmt: skip
    return out[0], out[1]


@njit(nogil=True, cache=True, error_model="numpy")
def query(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask, excl, K,
          curve, A, stop_at_end, unit, beta, weighting, l1, l2, PI, PF, n_cuts, C,
          order):  # fmt: skip
    """The search and the composition of its flows in one call (masks as `search`).

    Returns (action, status, demo, flat, dist, weight, point, progression,
    attraction): status 0 every row found K demos, 1 some row found fewer (its
    empty slots compose nothing; the act-only caller goes the general way), 2 X
    holds NaN or inf (nothing else computed)."""
    B, n = X.shape
    m = A.shape[1]
    action = np.empty((B, m))
    demo = np.empty((B, K), np.int64)
    flat = np.empty((B, K))
    dist_ = np.empty((B, K))
    weight = np.empty((B, K))
    point = np.empty((B, K, n))
    prog = np.empty((B, K, m))
    attr = np.empty((B, K, m))
    for b in range(B):
        for c in range(n):
            if not np.isfinite(X[b, c]):
                return action, 2, demo, flat, dist_, weight, point, prog, attr
    found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask,
                   excl, K, curve, demo, flat, dist_, PI, PF, n_cuts, order,
                   np.empty(0))  # fmt: skip
    status = 0
    for b in range(B):
        if found[b] < K:
            status = 1
    compose(X, demo, flat, dist_, F, A, ends, stop_at_end, unit, beta, weighting, l1, l2,
            weight, point, prog, attr, action, C)  # fmt: skip
    return action, status, demo, flat, dist_, weight, point, prog, attr
