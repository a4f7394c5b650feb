"""Nearest-demo search backends: distances to every demo state, per-demo min and argmin.

The hot path of every policy call. Every backend shares one interface:

* "numpy": broadcasting over all states, then segment reductions
  (`np.minimum.reduceat`); the reference, no extra dependency;
* "tree": a k-d tree on a Euclidean embedding that bounds the metric from
  below; fetches nearest states until the bound proves the answer exact
  (per-demo minima of the K best demos, and the segments the curve
  projection needs), for large demo sets;
* "ann": approximate (hnswlib HNSW, one thread, fixed seed) on the same
  embedding: a fixed number of neighbours per query, grouped by demo; for
  millions of states; its recall is measured by `gpi bench latency`;
* "blocks": exact branch and bound on bounding boxes of consecutive demo
  states (`gpi.bounds`), compiled; visits only the boxes that can hold
  one of the K best demos; the default with numba for Euclidean and angle
  metrics;
* "brute": a compiled (numba) loop over the states of a feature-major copy,
  computing the metric inline with the per-demo min and argmin in the same
  pass, into preallocated buffers; and the exact curve projection's
  per-segment minimisation in compiled code too. Needs the `fast` extra.

The exact backends return the same demos, points and distances (tested);
"auto" picks "blocks" (or "brute" for metrics without box bounds) when
numba is installed, else "numpy".
"""

from __future__ import annotations

import numpy as np

from gpi.metrics import Angle, AxialAngle, Cosine, Euclidean, Quaternion, StateMetric

__all__ = [
    "BACKENDS",
    "resolve_backend",
    "MetricProgram",
    "numba_available",
    "TreeIndex",
    "AnnIndex",
    "lower_bound_embedding",
]

BACKENDS = ("auto", "numpy", "brute", "blocks", "tree", "ann")

# Term kinds understood by the compiled kernels.
_EUCLID, _ANGLE, _QUAT, _COSINE = 0, 1, 2, 3


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(name: str, metric: StateMetric | None = None) -> str:
    """'auto' → 'blocks' with numba when the metric has box bounds (Euclidean and
    angle terms), else 'brute' with numba, else 'numpy'; unknown names raise."""
    if name not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {name!r}")
    if name == "auto":
        if not numba_available():
            return "numpy"
        if metric is not None and _fusable_metric(metric):
            return "blocks"
        return "brute"
    if name in ("brute", "blocks") and not numba_available():
        raise ValueError(f"backend: {name!r} needs numba; pip install 'gpi-imitation[fast]'")
    if name == "blocks" and metric is not None and not _fusable_metric(metric):
        kinds = sorted({t.metric.kind for t in metric.terms})
        raise ValueError(
            f"backend 'blocks': needs Euclidean and angle terms only (box bounds), the "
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


def _fusable_metric(metric: StateMetric) -> bool:
    return all(type(t.metric) in (Euclidean, Angle, AxialAngle) for t in metric.terms)


class MetricProgram:
    """A StateMetric flattened into arrays the compiled kernels read."""

    def __init__(self, metric: StateMetric):
        kinds, weights, periods, ptr, idx = [], [], [], [0], []
        for t in metric.terms:
            m = t.metric
            if isinstance(m, Quaternion):
                kinds.append(_QUAT)
                periods.append(0.0)
            elif isinstance(m, (Angle, AxialAngle)):
                kinds.append(_ANGLE)
                periods.append(m.period)
            elif isinstance(m, Cosine):
                kinds.append(_COSINE)
                periods.append(0.0)
            elif isinstance(m, Euclidean):
                kinds.append(_EUCLID)
                periods.append(0.0)
            else:
                raise ValueError(f"backend 'brute': no compiled kernel for metric {m!r}")
            weights.append(t.weight)
            idx.extend(t.index)
            ptr.append(len(idx))
        self.kinds = np.asarray(kinds, np.int64)
        self.weights = np.asarray(weights, np.float64)
        self.periods = np.asarray(periods, np.float64)
        self.ptr = np.asarray(ptr, np.int64)
        self.idx = np.asarray(idx, np.int64)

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
        """Generated kernels cover Euclidean and angle terms."""
        return all(k in (_EUCLID, _ANGLE) for k in self.kinds)


_kernels = None


def kernels():
    """Compile (once, cached on disk) and return the numba kernels."""
    global _kernels
    if _kernels is not None:
        return _kernels
    import numba

    njit = numba.njit(cache=True, nogil=True, fastmath=False)

    @njit
    def term_distance(kind, period, x, F, j, idx, lo, hi):
        # distance of one term between query x (n,) and state j of F (n, N)
        if kind == 0:
            acc = 0.0
            for c in range(lo, hi):
                d = x[idx[c]] - np.float64(F[idx[c], j])
                acc += d * d
            return np.sqrt(acc)
        if kind == 1:
            acc = 0.0
            half = 0.5 * period
            for c in range(lo, hi):
                d = x[idx[c]] - np.float64(F[idx[c], j])
                d = (d + half) % period - half
                acc += d * d
            return np.sqrt(acc)
        if kind == 2:
            dot = 0.0
            for c in range(lo, hi):
                dot += x[idx[c]] * np.float64(F[idx[c], j])
            c_ = min(abs(dot), 1.0)
            return 2.0 * np.arccos(c_)
        dot = 0.0
        na = 0.0
        nb = 0.0
        for c in range(lo, hi):
            dot += x[idx[c]] * np.float64(F[idx[c], j])
            na += x[idx[c]] * x[idx[c]]
            nb += np.float64(F[idx[c], j]) * np.float64(F[idx[c], j])
        return 1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), 1e-12)

    @njit
    def distance(x, F, j, kinds, weights, periods, ptr, idx):
        total = 0.0
        for t in range(kinds.size):
            total += weights[t] * term_distance(
                kinds[t], periods[t], x, F, j, idx, ptr[t], ptr[t + 1]
            )
        return total

    @njit
    def nearest_per_demo(
        X, F, starts, ends, mask, kinds, weights, periods, ptr, idx, D, dmin, amin
    ):
        # X (B, n); F (n, N) feature-major; mask (B, N) or (0, 0) for none.
        # Writes D (B, N), dmin (B, E), amin (B, E) in place. Term by term over
        # contiguous feature rows, so the inner loops over states vectorise.
        B = X.shape[0]
        N = F.shape[1]
        E = starts.size
        use_mask = mask.shape[0] > 0
        acc = np.empty(N)
        for b in range(B):
            x = X[b]
            Db = D[b]
            for j in range(N):
                Db[j] = 0.0
            for t in range(kinds.size):
                kind, w, lo, hi = kinds[t], weights[t], ptr[t], ptr[t + 1]
                for j in range(N):
                    acc[j] = 0.0
                if kind == 0:
                    for c in range(lo, hi):
                        xc = x[idx[c]]
                        row = F[idx[c]]
                        for j in range(N):
                            d = xc - row[j]
                            acc[j] += d * d
                    for j in range(N):
                        Db[j] += w * np.sqrt(acc[j])
                elif kind == 1:
                    period = periods[t]
                    half = 0.5 * period
                    for c in range(lo, hi):
                        xc = x[idx[c]]
                        row = F[idx[c]]
                        for j in range(N):
                            d = xc - row[j] + half
                            d = d - period * np.floor(d / period) - half
                            acc[j] += d * d
                    for j in range(N):
                        Db[j] += w * np.sqrt(acc[j])
                else:
                    for j in range(N):
                        Db[j] += w * term_distance(kind, 0.0, x, F, j, idx, lo, hi)
            if use_mask:
                for j in range(N):
                    if not mask[b, j]:
                        Db[j] = np.inf
            for e in range(E):
                best = np.inf
                arg = starts[e]
                for j in range(starts[e], ends[e]):
                    if Db[j] < best:
                        best = Db[j]
                        arg = j
                dmin[b, e] = best
                amin[b, e] = arg

    @njit
    def interp_distance(x, F, j, s, kinds, weights, periods, ptr, idx, buf):
        # distance from x to the point at fraction s of segment (j, j + 1), each term
        # interpolated along its own geodesic (as StateMetric.interpolate)
        total = 0.0
        for t in range(kinds.size):
            lo, hi = ptr[t], ptr[t + 1]
            kind = kinds[t]
            if kind == 2:  # slerp with sign alignment
                dot = 0.0
                for c in range(lo, hi):
                    dot += np.float64(F[idx[c], j]) * np.float64(F[idx[c], j + 1])
                sign = -1.0 if dot < 0 else 1.0
                cth = min(abs(dot), 1.0)
                th = np.arccos(cth)
                st = np.sin(th)
                if st < 1e-9:
                    wa, wb = 1.0 - s, s
                else:
                    wa, wb = np.sin((1.0 - s) * th) / st, np.sin(s * th) / st
                for c in range(lo, hi):
                    a = np.float64(F[idx[c], j])
                    buf[c - lo] = wa * a + wb * sign * np.float64(F[idx[c], j + 1])
            else:
                for c in range(lo, hi):
                    a = np.float64(F[idx[c], j])
                    bb = np.float64(F[idx[c], j + 1])
                    if kind == 1:
                        half = 0.5 * periods[t]
                        dd = (a - bb + half) % periods[t] - half
                        buf[c - lo] = a - s * dd
                    else:
                        buf[c - lo] = a + s * (bb - a)
            # term distance between x and buf
            if kind == 0 or kind == 1:
                acc = 0.0
                for c in range(lo, hi):
                    d = x[idx[c]] - buf[c - lo]
                    if kind == 1:
                        half = 0.5 * periods[t]
                        d = (d + half) % periods[t] - half
                    acc += d * d
                total += weights[t] * np.sqrt(acc)
            elif kind == 2:
                dot = 0.0
                for c in range(lo, hi):
                    dot += x[idx[c]] * buf[c - lo]
                total += weights[t] * 2.0 * np.arccos(min(abs(dot), 1.0))
            else:
                dot = 0.0
                na = 0.0
                nb = 0.0
                for c in range(lo, hi):
                    dot += x[idx[c]] * buf[c - lo]
                    na += x[idx[c]] * x[idx[c]]
                    nb += buf[c - lo] * buf[c - lo]
                total += weights[t] * (1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), 1e-12))
        return total

    @njit
    def solve_segments(x, F, seg, kinds, weights, periods, ptr, idx, s_out, d_out):
        # golden-section search of s in [0, 1] on each segment (convex for sums of
        # norms), then the better of it and the two ends, as the numpy path does
        g = (np.sqrt(5.0) - 1.0) / 2.0
        buf = np.empty(idx.size)
        for m in range(seg.size):
            j = seg[m]
            lo, hi = 0.0, 1.0
            c = hi - g * (hi - lo)
            e = lo + g * (hi - lo)
            fc = interp_distance(x, F, j, c, kinds, weights, periods, ptr, idx, buf)
            fe = interp_distance(x, F, j, e, kinds, weights, periods, ptr, idx, buf)
            for _ in range(40):  # golden section, one new point per pass
                if fc < fe:
                    hi = e
                    e = c
                    fe = fc
                    c = hi - g * (hi - lo)
                    fc = interp_distance(x, F, j, c, kinds, weights, periods, ptr, idx, buf)
                else:
                    lo = c
                    c = e
                    fc = fe
                    e = lo + g * (hi - lo)
                    fe = interp_distance(x, F, j, e, kinds, weights, periods, ptr, idx, buf)
            s = 0.5 * (lo + hi)
            best_s = s
            best = interp_distance(x, F, j, s, kinds, weights, periods, ptr, idx, buf)
            d0 = interp_distance(x, F, j, 0.0, kinds, weights, periods, ptr, idx, buf)
            if d0 < best:
                best, best_s = d0, 0.0
            d1 = interp_distance(x, F, j, 1.0, kinds, weights, periods, ptr, idx, buf)
            if d1 < best:
                best, best_s = d1, 1.0
            s_out[m] = best_s
            d_out[m] = best

    _kernels = {
        "nearest_per_demo": nearest_per_demo,
        "solve_segments": solve_segments,
    }
    return _kernels


_fused_cache: dict = {}


def fused_nearest_kernel(program: MetricProgram):
    """A kernel generated for this metric: one pass over the states computes every
    term inline (unrolled), the total and each demo's min/argmin.

    Same operations in the same order as the numpy path, so the same bits:
    norms as sequential sums of squares, angles wrapped like np.mod (fmod, then
    + period when negative), terms summed in order. Only Euclidean and angle
    terms are fused; other metrics use `kernels()["nearest_per_demo"]`.
    """
    key = ("nearest", program.key)
    if key in _fused_cache:
        return _fused_cache[key]
    if not program.fusable:
        _fused_cache[key] = None
        return None
    import numba

    ind = " " * 12

    def coord(c, f, kind, per):
        if kind == _EUCLID:
            return [f"{ind}e{c} = x{f} - F[{f}, j]"]
        return _wrap_lines(f"e{c}", f"x{f} - F[{f}, j]", per, ind)

    body, total = _distance_lines(program, coord, ind)
    body.append(f"            d = {total}")
    feats = sorted({int(i) for i in program.idx})
    loads = "\n".join(f"        x{f} = X[b, {f}]" for f in feats)
    src = f"""
def fused(X, F, starts, ends, mask, D, dmin, amin):
    use_mask = mask.shape[0] > 0
    for b in range(X.shape[0]):
{loads}
        for e in range(starts.size):
          best = np.inf
          arg = starts[e]
          for j in range(starts[e], ends[e]):
{chr(10).join(body)}
            if use_mask and not mask[b, j]:
                d = np.inf
            D[b, j] = d
            if d < best:
                best = d
                arg = j
          dmin[b, e] = best
          amin[b, e] = arg
"""
    scope = {"np": np}
    exec(compile(src, "<gpi fused nearest kernel>", "exec"), scope)
    fn = numba.njit(nogil=True)(scope["fused"])
    _fused_cache[key] = fn
    return fn


def _wrap_lines(var: str, expr: str, per: float, indent: str) -> list[str]:
    """Lines setting `var` = np.mod(expr + p/2, p) − p/2, bit for bit (see above)."""
    half = 0.5 * per
    return [
        f"{indent}{var} = {expr} + {half!r}",
        f"{indent}if {var} >= {per!r}:",
        f"{indent}    {var} = {var} - {per!r} if {var} < {2 * per!r} else np.fmod({var}, {per!r})",
        f"{indent}elif {var} < 0.0:",
        f"{indent}    if {var} < {-per!r}:",
        f"{indent}        {var} = np.fmod({var}, {per!r})",
        f"{indent}    if {var} < 0.0:",
        f"{indent}        {var} = {var} + {per!r}",
        f"{indent}{var} = {var} - {half!r}",
    ]


def _distance_lines(program: MetricProgram, coord, indent: str) -> tuple[list[str], str]:
    """Source lines computing each term t{t} = w·sqrt(Σ e_c²) (e_c from `coord`), in the
    numpy path's order, and the expression summing the terms in order."""
    lines = []
    for t, kind in enumerate(program.kinds):
        parts = []
        for c in range(program.ptr[t], program.ptr[t + 1]):
            lines += coord(c, int(program.idx[c]), kind, float(program.periods[t]))
            parts.append(f"e{c} * e{c}")
        acc = parts[0]
        for p in parts[1:]:
            acc = f"({acc}) + {p}"
        lines.append(f"{indent}t{t} = {program.weights[t]!r} * np.sqrt({acc})")
    total = "t0"
    for t in range(1, program.kinds.size):
        total = f"({total}) + t{t}"
    return lines, total


def fused_refine_kernel(program: MetricProgram):
    """Per-row top-K for a batch, with the curve refinement (bound pruning + golden
    section on each candidate segment) generated for this metric, the
    interpolated distance written out inline.

    Mirrors the numpy path: points a + s·(b − a) on Euclidean coordinates and
    a − s·wrap(a − b) on angles, then the metric's distance.
    """
    key = ("rows", program.key)
    if key in _fused_cache:
        return _fused_cache[key]
    if not program.fusable:
        _fused_cache[key] = None
        return None
    import numba

    src = (
        segment_solver_source(program)
        + """

def refine(x, F, row, rmin, seg_len, seg_valid, starts, ends, K, best_d, best_i):
    kth = np.sort(rmin)[K - 1]
    for e in range(starts.size):
        for j in range(starts[e], ends[e] - 1):
            if not seg_valid[j]:
                continue
            a = row[j]
            b = row[j + 1]
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            bound = 0.5 * (a + b - seg_len[j])
            if not (bound < rmin[e] and bound <= kth):
                continue
            best, best_s = solve(x, F, j)
            if best < best_d[e]:
                best_d[e] = best
                best_i[e] = j + best_s
"""
    )
    src += """

def rows(X, F, D, dmin, amin, seg_len, seg_valid, starts, ends, K, curve,
         out_demo, out_flat, out_dist):
    # every row of a batch: refine (if curve), then the K best demos, ties to the
    # lower demo index (as np.lexsort in the numpy path); no Python loop over B
    E = starts.size
    for b in range(X.shape[0]):
        best_d = dmin[b].copy()
        best_i = np.empty(E)
        for e in range(E):
            best_i[e] = amin[b, e]
        if curve:
            refine(X[b], F, D[b], dmin[b], seg_len, seg_valid, starts, ends, K, best_d, best_i)
        taken = np.zeros(E, np.bool_)
        for k in range(K):
            arg = -1
            for e in range(E):
                if taken[e]:
                    continue
                if arg < 0 or best_d[e] < best_d[arg]:
                    arg = e
            taken[arg] = True
            out_demo[b, k] = arg
            out_flat[b, k] = best_i[arg]
            out_dist[b, k] = best_d[arg]
"""
    scope = {"np": np}
    exec(compile(src, "<gpi fused refine kernel>", "exec"), scope)
    for name in ("segdist", "solve"):
        scope[name] = numba.njit(inline="always")(scope[name])
    scope["refine"] = numba.njit(nogil=True)(scope["refine"])
    fn = numba.njit(nogil=True)(scope["rows"])
    _fused_cache[key] = fn
    return fn


def segment_solver_source(program: MetricProgram) -> str:
    """Source of `segdist(x, F, j, s)`, the distance from x to the point at fraction s
    of segment (j, j + 1), and `solve(x, F, j)` → (distance, s) its minimum over
    s ∈ [0, 1], as `GPIPolicy._solve_segments` computes them: closed form for one
    Euclidean term, else golden section (d is convex along a segment for sums
    of norms) and the better of it and the two ends.

    Points are a + s·(b − a) on Euclidean coordinates and a − s·wrap(a − b) on
    angles (the metric's interpolation); states are read as float64.
    """
    ind = "    "

    def a_(f):
        return f"np.float64(F[{f}, j])"

    def b_(f):
        return f"np.float64(F[{f}, j + 1])"

    def coord(c, f, kind, per):
        if kind == _EUCLID:
            return [f"{ind}p{c} = {a_(f)} + s * ({b_(f)} - {a_(f)})", f"{ind}e{c} = x[{f}] - p{c}"]
        return (
            _wrap_lines(f"w{c}", f"{a_(f)} - {b_(f)}", per, ind)
            + [f"{ind}p{c} = {a_(f)} - s * w{c}"]
            + _wrap_lines(f"e{c}", f"x[{f}] - p{c}", per, ind)
        )

    lines, total = _distance_lines(program, coord, ind)
    src = ["def segdist(x, F, j, s):", *lines, f"{ind}return {total}", "", "def solve(x, F, j):"]
    if program.kinds.size == 1 and program.kinds[0] == _EUCLID:
        feats = [int(f) for f in program.idx]
        vv = " + ".join(f"({b_(f)} - {a_(f)}) * ({b_(f)} - {a_(f)})" for f in feats)
        wv = " + ".join(f"(x[{f}] - {a_(f)}) * ({b_(f)} - {a_(f)})" for f in feats)
        src += [
            f"{ind}vv = 0.0 + {vv}",
            f"{ind}s = 0.0",
            f"{ind}if vv > 0:",
            f"{ind}    s = min(max((0.0 + {wv}) / vv, 0.0), 1.0)",
            f"{ind}return segdist(x, F, j, s), s",
        ]
        return "\n".join(src) + "\n"
    src.append(
        """    g = (np.sqrt(5.0) - 1.0) / 2.0
    lo = 0.0
    hi = 1.0
    c = hi - g * (hi - lo)
    f = lo + g * (hi - lo)
    fc = segdist(x, F, j, c)
    ff = segdist(x, F, j, f)
    for _ in range(40):  # one new point per pass
        if fc < ff:
            hi = f
            f = c
            ff = fc
            c = hi - g * (hi - lo)
            fc = segdist(x, F, j, c)
        else:
            lo = c
            c = f
            fc = ff
            f = lo + g * (hi - lo)
            ff = segdist(x, F, j, f)
    s = 0.5 * (lo + hi)
    best_s = s
    best = segdist(x, F, j, s)
    d0 = segdist(x, F, j, 0.0)
    if d0 < best:
        best = d0
        best_s = 0.0
    d1 = segdist(x, F, j, 1.0)
    if d1 < best:
        best = d1
        best_s = 1.0
    return best, best_s
"""
    )
    return "\n".join(src)


def lower_bound_embedding(metric: StateMetric, X: np.ndarray) -> np.ndarray:
    """u(x) with ‖u(x) − u(y)‖ ≤ d(x, y): Euclidean terms as w·x, angles as chords.

    Angle coordinates embed as w·r·(cos(x/r), sin(x/r)), r = period/2π, whose
    chord 2r·sin(|Δ|/2r) ≤ |Δ|; then d = Σ_t w_t d_t ≥ Σ_t ‖Δu_t‖ ≥ ‖Δu‖.
    """
    parts = []
    for t, idx in zip(metric.terms, metric._idx):
        if not isinstance(t.metric, (Euclidean, Angle)):
            raise ValueError(
                f"metric term {t.name!r} ({t.metric.kind}) has no distance-bounding "
                "Euclidean embedding; use backend 'brute' or 'numpy'"
            )
        v = X[..., idx]
        if isinstance(t.metric, Angle):
            r = t.metric.period / (2.0 * np.pi)
            parts += [t.weight * r * np.cos(v / r), t.weight * r * np.sin(v / r)]
        else:
            parts.append(t.weight * v)
    return np.ascontiguousarray(np.concatenate(parts, axis=-1))


class TreeIndex:
    """A k-d tree (scipy cKDTree) on `lower_bound_embedding`: every state farther
    than e in the embedding is farther than e under the metric, which is what
    makes the search exact (see `GPIPolicy._tree_search`)."""

    def __init__(self, metric: StateMetric, states: np.ndarray):
        from scipy.spatial import cKDTree

        self.metric = metric
        try:
            self.tree = cKDTree(self.embed(states))
        except ValueError as exc:
            raise ValueError(f"backend 'tree': {exc}") from None

    def embed(self, X: np.ndarray) -> np.ndarray:
        return lower_bound_embedding(self.metric, X)

    @property
    def nbytes(self) -> int:
        t = self.tree
        return int(t.data.nbytes + t.indices.nbytes)


class AnnIndex:
    """HNSW (hnswlib) on `lower_bound_embedding`; one thread and a fixed seed, so
    the same demos give the same index and the same answers."""

    def __init__(
        self,
        metric: StateMetric,
        states: np.ndarray,
        neighbours: int = 256,
        M: int = 16,
        ef_construction: int = 100,
    ):
        import hnswlib

        self.metric = metric
        try:
            U = self.embed(states)
        except ValueError as exc:
            raise ValueError(f"backend 'ann': {exc}") from None
        self.neighbours = int(min(neighbours, len(U)))
        self.index = hnswlib.Index(space="l2", dim=U.shape[1])
        self.index.init_index(
            max_elements=len(U), M=M, ef_construction=ef_construction, random_seed=0
        )
        self.index.add_items(U, np.arange(len(U)), num_threads=1)
        self.index.set_ef(max(self.neighbours, 64))
        self.index.set_num_threads(1)
        self._bytes = int(U.nbytes + len(U) * M * 2 * 4)  # vectors + level-0 links

    def embed(self, X: np.ndarray) -> np.ndarray:
        return lower_bound_embedding(self.metric, X)

    def query(self, X: np.ndarray) -> np.ndarray:
        """(B, neighbours) state indices, nearest first."""
        labels, _ = self.index.knn_query(self.embed(X), k=self.neighbours, num_threads=1)
        return labels.astype(np.int64)

    @property
    def nbytes(self) -> int:
        return self._bytes
