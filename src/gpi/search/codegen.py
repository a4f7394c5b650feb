"""The compiled kernels: one generator writes them, per metric, to a module file.

Each metric's distance is written out term by term (unrolled over its
coordinates), so the compiled code has no loop over terms and no branch on
the term kind. The source goes to a module file named by its hash in the
kernel folder (`GPI_KERNEL_DIR`, else `$NUMBA_CACHE_DIR/gpi-kernels`, else
`~/.cache/gpi/kernels`; a temporary folder when none is writable) and is
imported from there, so numba's on-disk cache (`cache=True`) can keep the
machine code between processes: compilation happens once per metric and
machine, and a one-line message says so when it does.

One module holds everything compiled for one metric: the distance to a state
(`dist`), between consecutive states (`seglen`), to a point on a segment
(`segdist`), the curve projection's solver (`solve`, shared by every compiled
backend), the exhaustive kernels ("brute": `nearest`, `rows`), the branch and
bound ("blocks": `search`, `block_rows`) and, for Euclidean and angle
metrics, the composition of the flows (`compose`) and `act` in one call.

The solver. Along a segment, d(x, p(s)) is convex in s for sums of weighted
norms of affine functions, which is what Euclidean terms are. An angle
coordinate's wrapped difference is affine in s except where the query's
antipode passes (the difference jumps from +P/2 to −P/2, a local maximum of
the distance); a quaternion term 2·arccos|⟨q, slerp(s)⟩| is convex in s
except where ⟨q, slerp(s)⟩ = 0 (a maximum, π). So the segment is cut at
those points and golden-section search runs on each piece, where the sum is
convex: the minimum found is the exact one (to the bracket, 4e-9 of the
piece). A cosine term is unimodal alone (one critical point of ⟨x, p(s)⟩/|p(s)|,
in closed form, is cut at), but not convex: beside other terms each piece is
also cut in 8, and the answer is the best local minimum found (not a proof).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np

from gpi.metrics import _EPS
from gpi.search.program import ANGLE, COSINE, EUCLID, QUAT, MetricProgram

__all__ = ["kernel_module", "kernel_dir", "module_source"]

# A bound is trusted to this relative precision (rounding in the boxes' unwrapped
# angles and in the distance sums): a block is skipped only if bound·(1 − slack) > τ.
SLACK = 1e-9
# a cosine term beside other terms: pieces each segment is also cut into (see above)
MIXED_COSINE_CUTS = 8


# -- where modules live ----------------------------------------------------------------
def kernel_dir() -> Path:
    """The folder of generated kernel modules (created; writable)."""
    env = os.environ.get("GPI_KERNEL_DIR")
    if env:
        candidates = [Path(env)]
    else:
        candidates = []
        if os.environ.get("NUMBA_CACHE_DIR"):
            candidates.append(Path(os.environ["NUMBA_CACHE_DIR"]) / "gpi-kernels")
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        candidates.append(Path(xdg) / "gpi" / "kernels")
    candidates.append(Path(tempfile.gettempdir()) / f"gpi-kernels-{os.getuid()}")
    for path in candidates:
        try:
            path.mkdir(parents=True, exist_ok=True)
            probe = path / f".probe-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
            return path
        except OSError:
            continue
    raise OSError(f"no writable folder for compiled kernels among {candidates}")


_modules: dict[str, ModuleType] = {}
_announced: set[str] = set()


def kernel_module(
    program: MetricProgram, actuated: tuple[int, ...] | None = None, gain=None
) -> ModuleType:
    """The compiled kernels for this metric (and, with `actuated`, its composition)."""
    import numba

    src = module_source(program, actuated, gain)
    digest = hashlib.sha256((src + numba.__version__).encode()).hexdigest()[:24]
    name = f"gpi_kernels_{digest}"
    if name in _modules:
        return _modules[name]
    folder = kernel_dir()
    path = folder / f"{name}.py"
    if not path.exists() or path.read_text() != src:
        tmp = folder / f".{name}.{os.getpid()}.tmp"
        tmp.write_text(src)
        os.replace(tmp, path)  # atomic: a reader sees the old file or the whole new one
    cached = (
        list((folder / "__pycache__").glob(f"{name}.*.nbi"))
        if (folder / "__pycache__").is_dir()
        else []
    )
    if not cached and name not in _announced and not os.environ.get("GPI_QUIET"):
        _announced.add(name)
        print(
            "gpi: compiling the search kernels for this metric "
            f"(once per machine; cached in {folder})",
            file=sys.stderr,
        )
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _modules[name] = module
    return module


# -- source ----------------------------------------------------------------------------
def _wrap_lines(var: str, expr: str, per: float, indent: str) -> list[str]:
    """Lines setting `var` = np.mod(expr + p/2, p) − p/2, bit for bit as numpy: fmod,
    then + p when negative."""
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


def _sum(parts: list[str]) -> str:
    """Left-to-right sum as source (numpy's order for a handful of terms)."""
    acc = parts[0]
    for p in parts[1:]:
        acc = f"({acc}) + {p}"
    return acc


def _distance_lines(program: MetricProgram, coord, point, query, ind: str):
    """Lines computing t{t} for each term and the expression summing them in order.

    Euclidean and angle terms: `coord(c, f, kind, period)` → lines setting e{c},
    the (wrapped) difference of coordinate f; t = w·sqrt(Σ e²). Quaternion and
    cosine terms: `point(c, f)` → (lines, expression) of the other point's
    coordinate f, `query(f)` the query's; products summed as numpy does.
    """
    lines = []
    for t, kind in enumerate(program.kinds):
        w = repr(float(program.weights[t]))
        cs = list(range(program.ptr[t], program.ptr[t + 1]))
        if kind in (EUCLID, ANGLE):
            parts = []
            for c in cs:
                lines += coord(c, int(program.idx[c]), kind, float(program.periods[t]))
                parts.append(f"e{c} * e{c}")
            lines.append(f"{ind}t{t} = {w} * np.sqrt({_sum(parts)})")
            continue
        vals = []
        for c in cs:
            more, expr = point(c, int(program.idx[c]))
            lines += more
            lines.append(f"{ind}v{c} = {expr}")
            vals.append((query(int(program.idx[c])), f"v{c}"))
        dot = _sum([f"{q} * {v}" for q, v in vals])
        if kind == QUAT:
            lines.append(f"{ind}t{t} = {w} * (2.0 * np.arccos(min(abs({dot}), 1.0)))")
        else:
            na = _sum([f"{q} * {q}" for q, _ in vals])
            nb = _sum([f"{v} * {v}" for _, v in vals])
            lines.append(
                f"{ind}t{t} = {w} * (1.0 - ({dot}) / max(np.sqrt({na}) * np.sqrt({nb}), {_EPS!r}))"
            )
    return lines, _sum([f"t{t}" for t in range(program.kinds.size)])


def _a(f: int) -> str:
    return f"np.float64(F[{f}, j])"


def _b(f: int) -> str:
    return f"np.float64(F[{f}, j + 1])"


def _x(f: int) -> str:
    return f"x[{f}]"


def _d(f: int) -> str:
    return f"({_b(f)} - {_a(f)})"


def _dot_lines(ind: str, cs: list[int], **dots) -> list[str]:
    """Lines `name = Σ_f u(f)·v(f)` over coordinates cs, one per keyword name=(u, v)."""
    return [
        f"{ind}{name} = {_sum([f'{u(f)} * {v(f)}' for f in cs])}" for name, (u, v) in dots.items()
    ]


def _slerp_lines(t: int, ind: str) -> list[str]:
    """Term t's slerp weights wa, wb (and the sign qs of b) at s, from qd = ⟨a, b⟩: as
    Quaternion.interpolate (sign-aligned b; linear where the arc is tiny)."""
    return [
        f"{ind}qs{t} = -1.0 if qd{t} < 0 else 1.0",
        f"{ind}qh{t} = np.arccos(min(abs(qd{t}), 1.0))",
        f"{ind}qn{t} = np.sin(qh{t})",
        f"{ind}if qn{t} < 1e-9:",
        f"{ind}    wa{t} = 1.0 - s",
        f"{ind}    wb{t} = s",
        f"{ind}else:",
        f"{ind}    wa{t} = np.sin((1.0 - s) * qh{t}) / qn{t}",
        f"{ind}    wb{t} = np.sin(s * qh{t}) / qn{t}",
    ]


def _state_source(program: MetricProgram) -> list[str]:
    """dist(x, F, j): query to state j; seglen(F, j): state j to state j + 1."""
    ind = "    "

    def state_coord(c, f, kind, per):
        if kind == EUCLID:
            return [f"{ind}e{c} = x[{f}] - {_a(f)}"]
        return _wrap_lines(f"e{c}", f"x[{f}] - {_a(f)}", per, ind)

    def pair_coord(c, f, kind, per):
        if kind == EUCLID:
            return [f"{ind}e{c} = {_a(f)} - {_b(f)}"]
        return _wrap_lines(f"e{c}", f"{_a(f)} - {_b(f)}", per, ind)

    src = []
    for name, args, coord, point, query in (
        ("dist", "x, F, j", state_coord, lambda c, f: ([], _a(f)), lambda f: f"x[{f}]"),
        ("seglen", "F, j", pair_coord, lambda c, f: ([], _b(f)), _a),
    ):
        lines, total = _distance_lines(program, coord, point, query, ind)
        src += ["@njit(inline='always', cache=True)", f"def {name}({args}):", *lines,
                f"{ind}return {total}", "", ""]  # fmt: skip
    return src


def _segment_source(program: MetricProgram) -> list[str]:
    """segdist(x, F, j, s), breaks(x, F, j) and solve(x, F, j) → (distance, s)."""
    ind = "    "

    def coord(c, f, kind, per):
        if kind == EUCLID:
            return [f"{ind}p{c} = {_a(f)} + s * ({_b(f)} - {_a(f)})", f"{ind}e{c} = x[{f}] - p{c}"]
        return (
            _wrap_lines(f"w{c}", f"{_a(f)} - {_b(f)}", per, ind)
            + [f"{ind}p{c} = {_a(f)} - s * w{c}"]
            + _wrap_lines(f"e{c}", f"x[{f}] - p{c}", per, ind)
        )

    # quaternion terms interpolate by slerp with sign alignment (as Quaternion.interpolate)
    pre = []
    owner = {}
    for t, kind in enumerate(program.kinds):
        cs = list(range(program.ptr[t], program.ptr[t + 1]))
        for c in cs:
            owner[c] = t
        if kind == QUAT:
            pre += _dot_lines(ind, [int(program.idx[c]) for c in cs], **{f"qd{t}": (_a, _b)})
            pre += _slerp_lines(t, ind)

    def point(c, f):
        t = owner[c]
        if program.kinds[t] == QUAT:
            return [], f"wa{t} * {_a(f)} + wb{t} * qs{t} * {_b(f)}"
        return [], f"{_a(f)} + s * ({_b(f)} - {_a(f)})"

    lines, total = _distance_lines(program, coord, point, lambda f: f"x[{f}]", ind)
    src = ["@njit(inline='always', cache=True)", "def segdist(x, F, j, s):", *pre, *lines,
           f"{ind}return {total}", "", ""]  # fmt: skip

    # the points where a term stops being convex along the segment (see the module doc)
    brk = []
    n_brk = 0
    mixed = program.kinds.size > 1
    for t, kind in enumerate(program.kinds):
        cs = [int(program.idx[c]) for c in range(program.ptr[t], program.ptr[t + 1])]
        if kind == ANGLE:
            per = float(program.periods[t])
            for f in cs:
                k = f"k{n_brk}"
                n_brk += 1
                brk += _wrap_lines("w", f"{_a(f)} - {_b(f)}", per, ind)
                brk += _wrap_lines("r", f"x[{f}] - {_a(f)}", per, ind)
                brk += [
                    f"{ind}{k} = 2.0",
                    f"{ind}if w > 0.0:",
                    f"{ind}    {k} = ({0.5 * per!r} - r) / w",
                    f"{ind}elif w < 0.0:",
                    f"{ind}    {k} = ({-0.5 * per!r} - r) / w",
                ]
        elif kind == QUAT:
            k = f"k{n_brk}"
            n_brk += 1
            brk += _dot_lines(ind, cs, qd=(_a, _b), al=(_x, _a), be=(_x, _b))
            brk += [
                f"{ind}sg = -1.0 if qd < 0 else 1.0",
                f"{ind}th = np.arccos(min(abs(qd), 1.0))",
                f"{ind}be = sg * be",
                f"{ind}{k} = 2.0",
                f"{ind}if np.sin(th) < 1e-9:",
                f"{ind}    if al != be:",
                f"{ind}        {k} = al / (al - be)",
                f"{ind}else:",
                f"{ind}    u = np.arctan2(-al * np.sin(th), be - al * np.cos(th))",
                f"{ind}    if u <= 0.0:",
                f"{ind}        u = u + np.pi",
                f"{ind}    {k} = u / th",
            ]
        elif kind == COSINE:
            k = f"k{n_brk}"
            n_brk += 1
            brk += _dot_lines(
                ind, cs, al=(_x, _a), be=(_x, _d), ga=(_a, _a), de=(_a, _d), ep=(_d, _d)
            )
            brk += [
                f"{ind}den = be * de - al * ep",
                f"{ind}{k} = 2.0",
                f"{ind}if den != 0.0:",
                f"{ind}    {k} = (al * de - be * ga) / den",
            ]
            if mixed:
                for i in range(1, MIXED_COSINE_CUTS):
                    brk.append(f"{ind}k{n_brk} = {i / MIXED_COSINE_CUTS!r}")
                    n_brk += 1
    src += _prepared_source(program)
    src += _GOLDEN_SOURCE.splitlines() + ["", ""]
    src += ["@njit(cache=True)", "def solve(x, F, j):"]
    if program.kinds.size == 1 and program.kinds[0] == EUCLID:  # closed form
        fs = program.coords(0)
        vv = _sum([f"({_b(f)} - {_a(f)}) * ({_b(f)} - {_a(f)})" for f in fs])
        wv = _sum([f"(x[{f}] - {_a(f)}) * ({_b(f)} - {_a(f)})" for f in fs])
        src += [
            f"{ind}vv = 0.0 + {vv}",
            f"{ind}s = 0.0",
            f"{ind}if vv > 0:",
            f"{ind}    s = min(max((0.0 + {wv}) / vv, 0.0), 1.0)",
            f"{ind}return segdist(x, F, j, s), s",
            "",
            "",
        ]
        return src
    if n_brk == 0:
        return src + [f"{ind}return golden(x, F, j, 0.0, 1.0)", "", ""]
    src += brk
    # sort the cut points (a compare-and-swap network; a handful of them)
    for i in range(n_brk):
        for m in range(n_brk - 1 - i):
            src += [
                f"{ind}if k{m} > k{m + 1}:",
                f"{ind}    k{m}, k{m + 1} = k{m + 1}, k{m}",
            ]
    src += [f"{ind}best = np.inf", f"{ind}best_s = 0.0", f"{ind}lo = 0.0"]
    for m in range(n_brk):
        src += [
            f"{ind}if k{m} > lo and k{m} < 1.0:",
            f"{ind}    d, s = golden(x, F, j, lo, k{m})",
            f"{ind}    if d < best:",
            f"{ind}        best = d",
            f"{ind}        best_s = s",
            f"{ind}    lo = k{m}",
        ]
    src += [
        f"{ind}d, s = golden(x, F, j, lo, 1.0)",
        f"{ind}if d < best:",
        f"{ind}    best = d",
        f"{ind}    best_s = s",
        f"{ind}return best, best_s",
        "",
        "",
    ]
    return src


def _prepared_source(program: MetricProgram) -> list[str]:
    """segprep(F, j) and segval(x, F, P, s): segdist split in two, so that golden
    section reads the segment once and does per point only what depends on s.

    For Euclidean and angle terms P holds, per coordinate, the start a and the step
    (b − a, or wrap(a − b) on angles): p = a + s·(b − a) (a − s·w) and the distance
    are the same operations as in segdist, so the same bits. Other metrics: P = j
    and segval calls segdist.
    """
    ind = "    "
    if not all(k in (EUCLID, ANGLE) for k in program.kinds):
        return [
            "@njit(inline='always', cache=True)", "def segprep(F, j):", f"{ind}return j", "", "",
            "@njit(inline='always', cache=True)", "def segval(x, F, P, s):",
            f"{ind}return segdist(x, F, P, s)", "", "",
        ]  # fmt: skip
    prep, names = [], []
    for t, kind in enumerate(program.kinds):
        per = float(program.periods[t])
        for c in range(program.ptr[t], program.ptr[t + 1]):
            f = int(program.idx[c])
            prep.append(f"{ind}a{c} = {_a(f)}")
            if kind == EUCLID:
                prep.append(f"{ind}d{c} = {_b(f)} - a{c}")
            else:
                prep += _wrap_lines(f"d{c}", f"a{c} - {_b(f)}", per, ind)
            names += [f"a{c}", f"d{c}"]

    def coord(c, f, kind, per):
        k = 2 * (c - program.ptr[0])
        if kind == EUCLID:
            return [f"{ind}p{c} = P[{k}] + s * P[{k + 1}]", f"{ind}e{c} = x[{f}] - p{c}"]
        return [f"{ind}p{c} = P[{k}] - s * P[{k + 1}]"] + _wrap_lines(
            f"e{c}", f"x[{f}] - p{c}", per, ind
        )

    lines, total = _distance_lines(program, coord, None, None, ind)
    return [
        "@njit(inline='always', cache=True)", "def segprep(F, j):", *prep,
        f"{ind}return ({', '.join(names)},)", "", "",
        "@njit(inline='always', cache=True)", "def segval(x, F, P, s):", *lines,
        f"{ind}return {total}", "", "",
    ]  # fmt: skip


_GOLDEN_SOURCE = """@njit(cache=True)
def golden(x, F, j, a, z):
    # golden-section search of s in [a, z] (d convex there), then the better of it
    # and the two ends
    g = (np.sqrt(5.0) - 1.0) / 2.0
    P = segprep(F, j)
    lo = a
    hi = z
    c = hi - g * (hi - lo)
    f = lo + g * (hi - lo)
    fc = segval(x, F, P, c)
    ff = segval(x, F, P, f)
    for _ in range(40):  # one new point per pass: the bracket shrinks to 4e-9
        if fc < ff:
            hi = f
            f = c
            ff = fc
            c = hi - g * (hi - lo)
            fc = segval(x, F, P, c)
        else:
            lo = c
            c = f
            fc = ff
            f = lo + g * (hi - lo)
            ff = segval(x, F, P, f)
    s = 0.5 * (lo + hi)
    best_s = s
    best = segval(x, F, P, s)
    d0 = segval(x, F, P, a)
    if d0 < best:
        best = d0
        best_s = a
    d1 = segval(x, F, P, z)
    if d1 < best:
        best = d1
        best_s = z
    return best, best_s"""


_EXHAUSTIVE_SOURCE = """
@njit(nogil=True, cache=True)
def nearest(X, F, starts, ends, mask, D, dmin, amin):
    # one pass over the states: distance, then each demo's min and argmin
    use_mask = mask.shape[0] > 0
    for b in range(X.shape[0]):
        x = X[b]
        for e in range(starts.size):
            best = np.inf
            arg = starts[e]
            for j in range(starts[e], ends[e]):
                d = dist(x, F, j)
                if use_mask and not mask[b, j]:
                    d = np.inf
                D[b, j] = d
                if d < best:
                    best = d
                    arg = j
            dmin[b, e] = best
            amin[b, e] = arg


@njit(nogil=True, cache=True)
def refine(x, F, row, rmin, seg_len, seg_valid, starts, ends, K, best_d, best_i):
    # the curve projection on segments whose bound (D_j + D_j+1 - L_j)/2 can beat
    # their demo's nearest state and the K-th best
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


@njit(nogil=True, cache=True)
def rows(X, F, D, dmin, amin, seg_len, seg_valid, starts, ends, K, curve,
         out_demo, out_flat, out_dist):
    # per row: K_b = min(K, demos allowed in row b); refine (if curve), then the K_b
    # best demos, ties to the lower demo index; slots past K_b get demo -1
    E = starts.size
    for b in range(X.shape[0]):
        best_d = dmin[b].copy()
        best_i = np.empty(E)
        n_ok = 0
        for e in range(E):
            best_i[e] = amin[b, e]
            if np.isfinite(best_d[e]):
                n_ok += 1
        Kb = min(K, n_ok)
        if curve and Kb > 0:
            refine(X[b], F, D[b], dmin[b], seg_len, seg_valid, starts, ends, Kb, best_d, best_i)
        taken = np.zeros(E, np.bool_)
        for k in range(K):
            if k >= Kb:
                out_demo[b, k] = -1
                out_flat[b, k] = np.nan
                out_dist[b, k] = np.inf
                continue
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


def _bound_source(program: MetricProgram) -> list[str]:
    """bound(x, NB, i): a tree node's box; segbound(x, F, j): one segment's box (its
    two ends, angles unwrapped). Per coordinate the gap to [lo, hi] (on a circle,
    to the arc), summed as the metric sums its terms: a lower bound of the
    distance to anything inside."""
    ind = "    "

    def norm(weight: float, squares: list[str]) -> str:
        if len(squares) == 1:  # one coordinate needs no root (the gaps are >= 0)
            return f"{weight!r} * {squares[0].split(' * ')[0]}"
        return f"{weight!r} * np.sqrt({' + '.join(squares)})"

    def node_box(c, f, kind, per):
        return [f"{ind}lo = np.float64(NB[i, {f}])", f"{ind}hi = np.float64(NB[i, h + {f}])"]

    def segment_box(c, f, kind, per):
        lines = [f"{ind}a = {_a(f)}", f"{ind}z = {_b(f)}"]
        if kind == EUCLID:
            return lines + [f"{ind}lo = min(a, z)", f"{ind}hi = max(a, z)"]
        lines += _wrap_lines("w", "a - z", per, ind)
        return lines + [f"{ind}lo = min(a, a - w)", f"{ind}hi = max(a, a - w)"]

    src = []
    for head, box in (
        (["def bound(x, NB, i):", f"{ind}h = NB.shape[1] // 2"], node_box),
        (["def segbound(x, F, j):"], segment_box),
    ):
        src += ["@njit(inline='always', cache=True)", *head]
        total = []
        for t, kind in enumerate(program.kinds):
            if kind == QUAT:
                if box is segment_box:
                    continue  # 0: a valid bound (the node boxes bound the arcs)
                # the largest |⟨x, q⟩| over q in the box (the box holds each state up to
                # sign and the arcs between them, `blocks._block_boxes`): ≥ the true one
                src += [f"{ind}qa = 0.0", f"{ind}qb = 0.0"]
                for c in range(program.ptr[t], program.ptr[t + 1]):
                    f = int(program.idx[c])
                    src += box(c, f, kind, 0.0)
                    src += [
                        f"{ind}u = x[{f}] * lo",
                        f"{ind}v = x[{f}] * hi",
                        f"{ind}qa += max(u, v)",
                        f"{ind}qb += min(u, v)",
                    ]
                src.append(f"{ind}q{t} = 2.0 * np.arccos(min(max(qa, -qb, 0.0), 1.0))")
                total.append(f"{float(program.weights[t])!r} * q{t}")
                continue
            parts = []
            per = float(program.periods[t])
            for c in range(program.ptr[t], program.ptr[t + 1]):
                f = int(program.idx[c])
                src += box(c, f, kind, per)
                if kind == EUCLID:  # branch-free: one of the two gaps is 0
                    src.append(f"{ind}g{c} = max(lo - x[{f}], 0.0) + max(x[{f}] - hi, 0.0)")
                else:
                    # r ∈ [0, P): where x sits past lo on the circle; the arc is
                    # [0, hi − lo] (all of it when hi − lo ≥ P, then the gap is ≤ 0;
                    # rounding that leaves r just outside [0, P) also gives ≤ 0)
                    src += [
                        f"{ind}r = x[{f}] - lo",
                        f"{ind}r = r - {per!r} * np.floor(r * {1.0 / per!r})",
                        f"{ind}g{c} = max(min(r - (hi - lo), {per!r} - r), 0.0)",
                    ]
                parts.append(f"g{c} * g{c}")
            total.append(norm(program.weights[t], parts))
        src += [f"{ind}return {' + '.join(total) or '0.0'}", "", ""]
    return src


def _compose_source(program: MetricProgram, actuated, gain) -> list[str]:
    """compose(...): the compiled twin of `GPIPolicy.flows` + its weighted sum, and
    act(...): the blocks search and the composition in one call.

    Points interpolate each coordinate along its term's geodesic (linear, or
    a − s·wrap(a − b) on angles); the pull is gain·(p − x) (−gain·wrap(x − p) on
    angles) on robot coordinates, zero elsewhere and where an action coordinate
    drives no observed one (index −1). Slots with demo −1 (fewer demos allowed
    than K) get weight 0 and zero flows.
    """
    dim = program.dim
    angle, quat, robot = {}, {}, {}
    for t, kind in enumerate(program.kinds):
        for f in program.coords(t):
            if kind == ANGLE:
                angle[f] = float(program.periods[t])
            if kind == QUAT:
                quat[f] = t
            if program.roles[t] == "robot":
                robot[f] = {ANGLE: "angle", QUAT: "quaternion"}.get(kind, "euclidean")
    ind = " " * 12
    lines = []
    # quaternion terms: slerp with sign alignment (as Quaternion.interpolate)
    for t, kind in enumerate(program.kinds):
        if kind != QUAT:
            continue
        cs = program.coords(t)
        dot = " + ".join(f"np.float64(F[{f}, j0]) * np.float64(F[{f}, j1])" for f in cs)
        lines += [f"{ind}qd{t} = {dot}", *_slerp_lines(t, ind)]
    for f in range(dim):
        a, b = f"np.float64(F[{f}, j0])", f"np.float64(F[{f}, j1])"
        if f in quat:
            t = quat[f]
            lines.append(f"{ind}p{f} = wa{t} * {a} + wb{t} * (qs{t} * {b})")
        elif f in angle:
            lines += _wrap_lines(f"w{f}", f"{a} - {b}", angle[f], ind)
            lines.append(f"{ind}p{f} = {a} - s * w{f}")
        else:
            lines.append(f"{ind}p{f} = {a} + s * ({b} - {a})")
        lines.append(f"{ind}point[b, k, {f}] = p{f}")
    pulls = []
    # quaternion terms an action drives: the log map from x toward p (as Quaternion.pull)
    pulled = sorted({quat[f] for a_i, f in enumerate(actuated)
                     if f in quat and robot.get(f) and gain[a_i] != 0})  # fmt: skip
    for t in pulled:
        cs = program.coords(t)
        pulls += [
            f"{ind}qc{t} = {' + '.join(f'X[b, {f}] * p{f}' for f in cs)}",
            f"{ind}qg{t} = -1.0 if qc{t} < 0 else 1.0",
            f"{ind}qc{t} = min(abs(qc{t}), 1.0)",
            *[f"{ind}qv{f} = qg{t} * p{f} - qc{t} * X[b, {f}]" for f in cs],
            f"{ind}qm{t} = np.sqrt({' + '.join(f'qv{f} ** 2' for f in cs)})",
            f"{ind}qr{t} = np.arccos(qc{t})",
        ]
    for a_i, f in enumerate(actuated):
        kind = robot.get(f) if f >= 0 and gain[a_i] != 0 else None
        g = repr(float(gain[a_i]))  # pull in state units -> action units
        if kind == "quaternion":
            t = quat[f]
            pulls.append(
                f"{ind}pull{a_i} = (qr{t} * qv{f} / qm{t} if qm{t} > 1e-12 else 0.0) * {g}"
            )
        elif kind == "euclidean":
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
@njit(inline='always', cache=True)
def sched(p, du):
    if p[0] == 0.0:
        return p[1]
    return p[2] + (p[1] - p[2]) * np.exp(-du / p[3])


@njit(nogil=True, cache=True)
def compose(X, demo, flat, dist, F, A, ends, stop_at_end, unit, beta, l1, l2,
            weight, point, prog, attr, action):
    B, K = demo.shape
    N = F.shape[1]
    m = A.shape[1]
    for b in range(B):
        # w = softmax(−β d/unit); +inf distances (and empty slots) get weight 0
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
            if demo[b, k] < 0:
                weight[b, k] = 0.0
                for c in range(point.shape[2]):
                    point[b, k, c] = np.nan
                for c in range(m):
                    prog[b, k, c] = 0.0
                    attr[b, k, c] = 0.0
                continue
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


@njit(nogil=True, cache=True)
def act(X, F, bstart, bdemo, NB, child, starts, ends, block, K, curve, A, stop_at_end,
        unit, beta, l1, l2):
    # act for unrestricted queries: status 0 done, 1 some row found fewer than K
    # demos (the caller goes the general way), 2 X holds NaN or inf
    B, n = X.shape
    m = A.shape[1]
    action = np.empty((B, m))
    for b in range(B):
        for c in range(n):
            if not np.isfinite(X[b, c]):
                return action, 2
    demo = np.empty((B, K), np.int64)
    flat = np.empty((B, K))
    dist = np.empty((B, K))
    none = np.zeros((0, 0), np.bool_)
    found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, none, none,
                   np.zeros((0, 0), np.int64), K, curve, demo, flat, dist)
    for b in range(B):
        if found[b] < K:
            return action, 1
    compose(X, demo, flat, dist, F, A, ends, stop_at_end, unit, beta, l1, l2,
            np.empty((B, K)), np.empty((B, K, n)), np.empty((B, K, m)),
            np.empty((B, K, m)), action)
    return action, 0
"""
    return src.splitlines()


def module_source(program: MetricProgram, actuated=None, gain=None) -> str:
    """The whole kernel module for this metric (see the module docstring)."""
    src = [
        f"# generated by gpi.search.codegen for the metric {program.key!r}",
        "# (do not edit: the file name is the hash of this text)",
        "import numpy as np",
        "from numba import njit",
        "",
        "",
    ]
    src += _state_source(program)
    src += _segment_source(program)
    src += _EXHAUSTIVE_SOURCE.splitlines()
    if program.fusable:
        src += ["", ""] + _bound_source(program)
        src += _SEARCH_SOURCE.replace("SLACK", repr(1.0 - SLACK)).splitlines()
        if actuated is not None:
            g = np.ones(len(actuated)) if gain is None else np.asarray(gain, np.float64)
            src += _compose_source(program, [int(a) for a in actuated], g)
    return "\n".join(src) + "\n"


_SEARCH_SOURCE = """

@njit(inline='always', cache=True)
def bdemo_of(j, starts):
    # the demo holding flat state j (binary search in the demo starts)
    lo = 0
    hi = starts.size - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if starts[mid] <= j:
            lo = mid
        else:
            hi = mid - 1
    return lo


@njit(inline='always', cache=True)
def heap_push(hd, hi, hs, d, i):
    # a binary min-heap of (bound, node) in hd/hi[:hs]: add one, sifted up
    pos = hs
    while pos > 0:
        up = (pos - 1) // 2
        if hd[up] <= d:
            break
        hd[pos] = hd[up]
        hi[pos] = hi[up]
        pos = up
    hd[pos] = d
    hi[pos] = i
    return hs + 1


@njit(inline='always', cache=True)
def heap_pop(hd, hi, hs):
    # drop the root (least bound): the last entry to the root, sifted down
    hs -= 1
    if hs == 0:
        return hs
    d = hd[hs]
    i = hi[hs]
    pos = 0
    while True:
        c = 2 * pos + 1
        if c >= hs:
            break
        if c + 1 < hs and hd[c + 1] < hd[c]:
            c += 1
        if hd[c] >= d:
            break
        hd[pos] = hd[c]
        hi[pos] = hi[c]
        pos = c
    hd[pos] = d
    hi[pos] = i
    return hs


@njit(inline='always', cache=True)
def push(topd, tope, ntop, K, e, d):
    # keep the K best (distance, demo) pairs sorted; demo e's distance became d
    pos = -1
    for r in range(ntop):
        if tope[r] == e:
            pos = r
    if pos < 0:
        if ntop < K:
            pos = ntop
            ntop += 1
        elif d < topd[K - 1] or (d == topd[K - 1] and e < tope[K - 1]):
            pos = K - 1
        else:
            return ntop
    topd[pos] = d
    tope[pos] = e
    while pos > 0 and (
        topd[pos] < topd[pos - 1] or (topd[pos] == topd[pos - 1] and tope[pos] < tope[pos - 1])
    ):
        topd[pos], topd[pos - 1] = topd[pos - 1], topd[pos]
        tope[pos], tope[pos - 1] = tope[pos - 1], tope[pos]
        pos -= 1
    return ntop


@njit(nogil=True, cache=True)
def search(X, F, bstart, bdemo, NB, child, starts, ends, block,
           smask, dmask, excl, K, curve, out_demo, out_flat, out_dist):
    # per row: the K best demos under the restrictions, demo -1 past the number
    # found (fewer demos allowed than K); returns that number per row
    B = X.shape[0]
    E = starts.size
    n_nodes = child.size
    use_s = smask.shape[0] > 0
    use_d = dmask.shape[0] > 0
    n_ex = excl.shape[1] if excl.shape[0] > 0 else 0
    vd = np.full(E, np.inf)
    vj = np.full(E, -1, np.int64)
    cd = np.empty(E)
    ci = np.empty(E)
    touched = np.empty(E, np.int64)
    stack_d = np.empty(n_nodes)
    stack_i = np.empty(n_nodes, np.int64)
    seen_i = np.empty(n_nodes, np.int64)
    seen_d = np.empty(n_nodes)
    topd = np.empty(K)
    tope = np.empty(K, np.int64)
    found = np.empty(B, np.int64)
    cand_j = np.empty(64, np.int64)
    cand_b = np.empty(64)
    # the distances phase 1 computed, per visited block, reused by the curve phase
    sdist = np.empty(n_nodes * block)
    for b in range(B):
        x = X[b]
        nt = 0
        ntop = 0
        n_seen = 0
        tau = np.inf
        # 1. per-demo nearest states: best first. The pending node of least bound
        # comes off a binary heap and is followed down to a leaf, the nearer child
        # first, the farther one going onto the heap; every node whose bound
        # exceeds τ is skipped, and once the least pending bound does, the search
        # is done. (Depth first opened about 3.5× the leaves on dense data: τ fell
        # late.) Which leaves are visited changes nothing that is returned: every
        # block whose bound is within the final τ is visited either way.
        stack_d[0] = bound(x, NB, 0)
        stack_i[0] = 0
        hs = 1
        while hs > 0:
            lb = stack_d[0]
            node = stack_i[0]
            if lb * SLACK > tau:
                break
            hs = heap_pop(stack_d, stack_i, hs)
            while child[node] >= 0:  # descend, leaving the farther child for later
                c0 = child[node]
                l0 = bound(x, NB, c0)
                l1 = bound(x, NB, c0 + 1)
                if l1 < l0:
                    c0, l0, l1 = c0 + 1, l1, l0
                    c1 = c0 - 1
                else:
                    c1 = c0 + 1
                if l1 * SLACK <= tau:
                    hs = heap_push(stack_d, stack_i, hs, l1, c1)
                if l0 * SLACK > tau:
                    node = -1
                    break
                node = c0
                lb = l0
            if node < 0:
                continue
            i = -1 - child[node]
            e = bdemo[i]
            if use_d and not dmask[b, e]:
                continue
            bs = bstart[i]
            be = min(bs + block, ends[e])
            seen_i[n_seen] = i
            seen_d[n_seen] = lb
            n_seen += 1
            ex = False
            for r in range(n_ex):
                if excl[b, r] >= bs and excl[b, r] < be:
                    ex = True
            for j in range(bs, be):
                if use_s and not smask[b, j]:
                    continue
                if ex:
                    skip = False
                    for r in range(n_ex):
                        if excl[b, r] == j:
                            skip = True
                    if skip:
                        continue
                d = dist(x, F, j)
                sdist[(n_seen - 1) * block + (j - bs)] = d
                if d < vd[e] or (d == vd[e] and j < vj[e]):
                    if vj[e] < 0:
                        touched[nt] = e
                        nt += 1
                    vd[e] = d
                    vj[e] = j
                    ntop = push(topd, tope, ntop, K, e, d)
                    if ntop == K:
                        tau = topd[K - 1]
        found[b] = ntop
        for r in range(nt):
            e = touched[r]
            cd[e] = vd[e]
            ci[e] = vj[e]
        # 2. the curve projection: segments whose bound can beat their demo's
        # nearest state and the K-th best (as the exhaustive refinement), in the
        # blocks visited (every block whose bound is below τ was); then solved
        # nearest bound first, until the bound exceeds the K-th best distance on
        # the curves so far (no later segment can enter the K best or move them)
        if curve:
            nc = 0
            for r0 in range(n_seen):
                if seen_d[r0] * SLACK > tau:
                    continue
                i = seen_i[r0]
                e = bdemo[i]
                bs = bstart[i]
                be = min(bs + block, ends[e])
                for j in range(bs, min(bs + block, ends[e] - 1)):
                    ok = True
                    if use_s and not (smask[b, j] and smask[b, j + 1]):
                        ok = False
                    for r in range(n_ex):
                        if excl[b, r] == j or excl[b, r] == j + 1:
                            ok = False
                    if not ok:
                        continue
                    dj = sdist[r0 * block + (j - bs)]
                    if j + 1 < be:
                        dj1 = sdist[r0 * block + (j + 1 - bs)]
                    else:  # the next block's first state
                        dj1 = dist(x, F, j + 1)
                    bnd = 0.5 * (dj + dj1 - seglen(F, j))
                    if not (bnd < vd[e] and bnd <= tau):
                        continue
                    box = segbound(x, F, j)  # the segment's own box: tighter when long
                    if not (box * SLACK < vd[e] and box * SLACK <= tau):
                        continue
                    if nc == cand_j.size:
                        cand_j = np.concatenate((cand_j, np.empty(nc, np.int64)))
                        cand_b = np.concatenate((cand_b, np.empty(nc)))
                    # insertion by bound (a handful of candidates)
                    key = max(bnd, box) * SLACK
                    pos = nc
                    while pos > 0 and cand_b[pos - 1] > key:
                        cand_b[pos] = cand_b[pos - 1]
                        cand_j[pos] = cand_j[pos - 1]
                        pos -= 1
                    cand_b[pos] = key
                    cand_j[pos] = j
                    nc += 1
            nk = ntop  # topd/tope hold the K best per-demo nearest states
            for r in range(nc):
                if nk == K and cand_b[r] > topd[K - 1]:
                    break
                j = cand_j[r]
                e = bdemo_of(j, starts)
                best, best_s = solve(x, F, j)
                # strictly better, or an equal segment earlier in the demo
                # (the exhaustive pass visits segments in order)
                if best < cd[e] or (best == cd[e] and cd[e] < vd[e] and j + best_s < ci[e]):
                    if best < cd[e]:
                        nk = push(topd, tope, nk, K, e, best)
                    cd[e] = best
                    ci[e] = j + best_s
        # 3. the K best demos (ties to the lower demo index)
        ntop = 0
        for r in range(nt):
            e = touched[r]
            ntop = push(topd, tope, ntop, K, e, cd[e])
        for k in range(K):
            if k < ntop:
                e = tope[k]
                out_demo[b, k] = e
                out_flat[b, k] = ci[e]
                out_dist[b, k] = cd[e]
            else:
                out_demo[b, k] = -1
                out_flat[b, k] = np.nan
                out_dist[b, k] = np.inf
        for r in range(nt):
            e = touched[r]
            vd[e] = np.inf
            vj[e] = -1
    return found


@njit(nogil=True, cache=True)
def block_rows(X, F, bstart, bdemo, NB, child, starts, ends, block, smask, dmask, excl, K,
               curve):
    # the search with its outputs made inside the compiled call
    B = X.shape[0]
    demo = np.empty((B, K), np.int64)
    flat = np.empty((B, K))
    dist = np.empty((B, K))
    found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, smask, dmask,
                   excl, K, curve, demo, flat, dist)
    return demo, flat, dist, found
"""
