"""How states are compared: distances, their gradients, and the pull toward a point.

Two layers, as the paper's "Choice of Distance Metric" has them:

* base metrics on a vector of coordinates: `Euclidean`, `Quaternion`
  (geodesic 2·arccos|<q1,q2>|, so q and -q are the same rotation), `Angle`
  (SO(2), wrapped), `AxialAngle` (mod pi), `Cosine` (latent vectors);
* `StateMetric`, a weighted sum of base metrics over named slices of the
  state, each tagged `robot` (d_rob: ranks demos *and* shapes the attraction)
  or `env` (d_env: only ranks and weights demos).

Every function broadcasts over leading axes, so one call gives the distances
from a query to all demo states.

`pull(a, b)` is the displacement from a toward b in a's coordinates: the
negative Riemannian gradient of ½·d(a, b)² of the unweighted metric (for
Euclidean simply b - a). The attraction flow is λ2 times the pull of the
robot terms, so λ2 is the fraction of the gap closed per step whatever the
weights are; the weights only rank demos.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Angle",
    "AxialAngle",
    "Cosine",
    "Euclidean",
    "Metric",
    "Quaternion",
    "StateMetric",
    "Term",
    "as_state_metric",
    "compiled_kind",
    "user_metric_names",
    "metric_from_dict",
    "parse_metric_spec",
]

_EPS = 1e-12


class Metric:
    """A distance on vectors of `dim` coordinates (None: any length).

    Subclasses implement `distance`, `gradient`, `pull`, `interpolate`, all
    broadcasting over leading axes of `a` (..., k) and `b` (..., k).
    `geodesic` is True when `interpolate` moves at constant speed along a
    shortest path, d(a, interp(a, b, s)) = s·d(a, b), and the triangle
    inequality holds: the exact curve projection uses it to prune segments.
    """

    kind: str = ""
    dim: int | None = None
    geodesic: bool = True
    has_pull: bool = True

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def gradient(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∂d(a, b)/∂a, shape of the broadcast (..., k)."""
        raise NotImplementedError

    def pull(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{self.kind} metric has no pull: it cannot be a robot term")

    def interpolate(self, a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s)[..., None]
        return a + s * (b - a)

    def to_dict(self) -> dict:
        return {"type": self.kind}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))


class Euclidean(Metric):
    """‖a − b‖₂, for positions, joint angles without wrap, latent vectors."""

    kind = "euclidean"
    _compiled = "euclidean"  # read from this class only (see compiled_kind)

    def distance(self, a, b):
        return np.sqrt(np.sum((a - b) ** 2, axis=-1))

    def gradient(self, a, b):
        diff = a - b
        n = np.sqrt(np.sum(diff**2, axis=-1, keepdims=True))
        return np.divide(diff, n, out=np.zeros_like(diff, dtype=float), where=n > _EPS)

    def pull(self, a, b):
        return b - a


class Quaternion(Metric):
    """Rotation geodesic 2·arccos|⟨q1, q2⟩| for unit quaternions; q ≡ −q."""

    kind = "quaternion"
    _compiled = "quaternion"  # read from this class only (see compiled_kind)
    dim = 4

    def _cos(self, a, b):
        dot = np.sum(a * b, axis=-1)
        return dot, np.clip(np.abs(dot), 0.0, 1.0)

    def distance(self, a, b):
        _, c = self._cos(a, b)
        return 2.0 * np.arccos(c)

    def gradient(self, a, b):
        # d = 2 arccos(|a·b|) as a function on R^4 (the ambient partial derivative).
        dot, c = self._cos(a, b)
        sign = np.where(dot < 0, -1.0, 1.0)
        root = np.sqrt(np.maximum(1.0 - c**2, 0.0))
        scale = np.divide(-2.0 * sign, root, out=np.zeros_like(root), where=root > 1e-9)
        return scale[..., None] * np.broadcast_to(b, np.broadcast_shapes(a.shape, b.shape))

    def pull(self, a, b):
        # Log map on S^3 toward the sign-aligned b: the tangent step whose length is the
        # arc from a to b, so a + λ·pull moves a fraction λ of the way (to first order).
        dot, c = self._cos(a, b)
        sign = np.where(dot < 0, -1.0, 1.0)[..., None]
        bb = sign * b
        v = bb - c[..., None] * a
        nv = np.sqrt(np.sum(v**2, axis=-1, keepdims=True))
        theta = np.arccos(c)[..., None]
        return np.divide(theta * v, nv, out=np.zeros_like(v, dtype=float), where=nv > 1e-12)

    def interpolate(self, a, b, s):
        dot, c = self._cos(a, b)
        sign = np.where(dot < 0, -1.0, 1.0)[..., None]
        bb = sign * b
        theta = np.arccos(c)[..., None]
        s = np.asarray(s, dtype=float)[..., None]
        sin_t = np.sin(theta)
        small = sin_t < 1e-9
        safe = np.where(small, 1.0, sin_t)
        wa = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
        wb = np.where(small, s, np.sin(s * theta) / safe)
        return wa * a + wb * bb


class Angle(Metric):
    """Angles on a circle of the given period (2π: SO(2)); differences wrap.

    For several angle coordinates the distance is Euclidean on the torus.
    """

    kind = "angle"
    _compiled = "angle"  # read from this class only (see compiled_kind)

    def __init__(self, period: float = 2.0 * np.pi):
        if not period > 0:
            raise ValueError(f"period: expected > 0, got {period!r}")
        self.period = float(period)

    def wrap(self, delta):
        """Wrap a difference into [−period/2, period/2)."""
        half = 0.5 * self.period
        return np.mod(delta + half, self.period) - half

    def distance(self, a, b):
        return np.sqrt(np.sum(self.wrap(a - b) ** 2, axis=-1))

    def gradient(self, a, b):
        diff = self.wrap(a - b)
        n = np.sqrt(np.sum(diff**2, axis=-1, keepdims=True))
        return np.divide(diff, n, out=np.zeros_like(diff, dtype=float), where=n > _EPS)

    def pull(self, a, b):
        return -self.wrap(a - b)

    def interpolate(self, a, b, s):
        s = np.asarray(s)[..., None]
        return a - s * self.wrap(a - b)

    def to_dict(self):
        return {"type": self.kind, "period": self.period}

    def __repr__(self):
        return f"Angle(period={self.period!r})"


class AxialAngle(Angle):
    """Axial angle: directions without sign (mod π), e.g. a symmetric bar."""

    kind = "axial_angle"
    _compiled = "axial_angle"  # read from this class only (see compiled_kind)

    def __init__(self):
        super().__init__(period=np.pi)

    def to_dict(self):
        return {"type": self.kind}

    def __repr__(self):
        return "AxialAngle()"


class Cosine(Metric):
    """1 − cos(a, b), for latent embeddings; ranks demos only (no pull)."""

    kind = "cosine"
    _compiled = "cosine"  # read from this class only (see compiled_kind)
    geodesic = False
    has_pull = False

    def distance(self, a, b):
        na = np.sqrt(np.sum(a**2, axis=-1))
        nb = np.sqrt(np.sum(b**2, axis=-1))
        return 1.0 - np.sum(a * b, axis=-1) / np.maximum(na * nb, _EPS)

    def gradient(self, a, b):
        na = np.sqrt(np.sum(a**2, axis=-1, keepdims=True))
        nb = np.sqrt(np.sum(b**2, axis=-1, keepdims=True))
        dot = np.sum(a * b, axis=-1, keepdims=True)
        denom = np.maximum(na * nb, _EPS)
        return -(b / denom - dot * a / np.maximum(na**3 * nb, _EPS))


_BASE = {cls.kind: cls for cls in (Euclidean, Quaternion, Angle, AxialAngle, Cosine)}


def compiled_kind(metric: Metric) -> str | None:
    """The kernel kind that a built-in metric class declares for itself, else None.

    Read from the metric's exact class, never inherited: a subclass may change
    `distance` (`class Scaled(Euclidean)`), so only the built-in classes run on
    the compiled and embedding backends, and only they are saved by kind."""
    return type(metric).__dict__.get("_compiled")


def user_metric_names(metric: Metric | StateMetric) -> list[str]:
    """The class names of the metrics (or terms) that are not gpi's built-in classes."""
    metrics = [t.metric for t in metric.terms] if isinstance(metric, StateMetric) else [metric]
    return sorted({type(m).__name__ for m in metrics if compiled_kind(m) is None})


_ROLES = ("robot", "env")


@dataclass(frozen=True)
class Term:
    """One weighted part of a state metric: `weight · metric(x[index], y[index])`.

    role "robot" terms form d_rob (they shape the attraction and must cover
    actuated coordinates); role "env" terms form d_env (ranking only).
    """

    name: str
    index: tuple[int, ...]
    metric: Metric
    weight: float = 1.0
    role: str = "robot"

    def __post_init__(self):
        idx = self.index
        if isinstance(idx, slice):
            raise ValueError(f"term {self.name!r}: index must be a list of ints, not a slice")
        object.__setattr__(self, "index", tuple(int(i) for i in np.atleast_1d(idx)))
        if len(self.index) == 0:
            raise ValueError(f"term {self.name!r}: index selects no coordinate")
        if not isinstance(self.metric, Metric):
            raise ValueError(
                f"term {self.name!r}: metric must be a gpi Metric, got {self.metric!r}"
            )
        if self.metric.dim is not None and len(self.index) != self.metric.dim:
            raise ValueError(
                f"term {self.name!r}: {self.metric.kind} needs {self.metric.dim} coordinates, "
                f"index has {len(self.index)}"
            )
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise ValueError(
                f"term {self.name!r}: weight must be finite and > 0, got {self.weight!r}"
            )
        if self.role not in _ROLES:
            raise ValueError(
                f"term {self.name!r}: role must be 'robot' or 'env', got {self.role!r}"
            )
        if self.role == "robot" and not self.metric.has_pull:
            raise ValueError(
                f"term {self.name!r}: a {self.metric.kind} metric cannot be a robot term "
                "(it defines no pull); use role='env'"
            )

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "index": list(self.index),
            "metric": self.metric.to_dict(),
            "weight": float(self.weight),
            "role": self.role,
        }


class StateMetric:
    """d(x, y) = Σ_j w_j d_j(x[I_j], y[I_j]) = d_rob + d_env over named state slices.

    Args:
        terms: the weighted parts; robot terms may not share coordinates.
        dim: the state dimension n, checked against every index.
    """

    def __init__(self, terms: list[Term], dim: int):
        if len(terms) == 0:
            raise ValueError("terms: a state metric needs at least one term")
        names = [t.name for t in terms]
        if len(set(names)) != len(names):
            raise ValueError(f"terms: names must be unique, got {names}")
        for t in terms:
            if min(t.index) < 0 or max(t.index) >= dim:
                raise ValueError(
                    f"term {t.name!r}: index {list(t.index)} out of range for a {dim}-dim state"
                )
        if not any(t.role == "robot" for t in terms):
            # d_rob shapes the attraction −∇_{x'} d_rob: without a robot term it is zero
            raise ValueError(
                "terms: no robot term (role 'robot'); the attraction back onto the demos "
                "comes from d_rob, so at least one term must cover the actuated coordinates"
            )
        robot_cov: list[int] = [i for t in terms if t.role == "robot" for i in t.index]
        if len(set(robot_cov)) != len(robot_cov):
            raise ValueError("terms: robot terms may not share coordinates")
        self.terms = list(terms)
        self.dim = int(dim)
        self._idx = [np.asarray(t.index) for t in terms]
        # Interpolation is per coordinate; overlapping terms of different kinds would disagree.
        owner: dict[int, tuple] = {}
        consistent = True
        for t in terms:
            for i in t.index:
                key = (type(t.metric).__qualname__, repr(t.metric.to_dict()))
                if owner.setdefault(i, key) != key:
                    consistent = False
        self.geodesic = consistent and all(t.metric.geodesic for t in terms)

    # -- distances ---------------------------------------------------------------------
    def _sum(self, a, b, roles) -> np.ndarray:
        out = None
        for t, idx in zip(self.terms, self._idx):
            if t.role in roles:
                d = t.weight * t.metric.distance(a[..., idx], b[..., idx])
                out = d if out is None else out + d
        if out is None:
            shape = np.broadcast_shapes(np.shape(a)[:-1], np.shape(b)[:-1])
            out = np.zeros(shape)
        return out

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """d(a, b) over the broadcast of the leading axes."""
        return self._sum(a, b, _ROLES)

    def robot_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self._sum(a, b, ("robot",))

    def env_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self._sum(a, b, ("env",))

    def pairwise(self, X: np.ndarray, Y: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
        """(B, N) distances between rows of X (B, n) and Y (N, n)."""
        Y = np.asarray(Y, dtype=np.float64)  # float32 demos: the arithmetic stays float64
        B, N = X.shape[0], Y.shape[0]
        out = np.empty((B, N))
        rows = max(1, chunk // max(1, N * self.dim))
        for s in range(0, B, rows):
            out[s : s + rows] = self.distance(X[s : s + rows, None, :], Y[None, :, :])
        return out

    # -- the attraction ----------------------------------------------------------------
    def _per_robot_term(self, a, b, fn) -> np.ndarray:
        """fn(term, a_slice, b_slice) placed in each robot term's coordinates, zero elsewhere
        (robot terms do not share coordinates)."""
        out = np.zeros(np.broadcast_shapes(np.shape(a), np.shape(b)))
        for t, idx in zip(self.terms, self._idx):
            if t.role == "robot":
                out[..., idx] = fn(t, a[..., idx], b[..., idx])
        return out

    def robot_gradient(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∂d_rob(a, b)/∂a over all n state coordinates (zero outside robot terms)."""
        return self._per_robot_term(a, b, lambda t, x, y: t.weight * t.metric.gradient(x, y))

    def pull(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Displacement from a toward b in the robot coordinates (zero elsewhere)."""
        return self._per_robot_term(a, b, lambda t, x, y: t.metric.pull(x, y))

    def interpolate(self, a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Point at fraction s from a to b, along each term's geodesic."""
        s = np.asarray(s, dtype=float)
        out = a + s[..., None] * (b - a)
        for t, idx in zip(self.terms, self._idx):
            if type(t.metric) is not Euclidean:  # a subclass may interpolate its own way
                out[..., idx] = t.metric.interpolate(a[..., idx], b[..., idx], s)
        return out

    @property
    def robot_index(self) -> np.ndarray:
        return np.array(sorted(i for t in self.terms if t.role == "robot" for i in t.index), int)

    # -- saving ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"type": "state", "dim": self.dim, "terms": [t.to_dict() for t in self.terms]}

    def __repr__(self) -> str:
        parts = ", ".join(
            f"{t.name}:{t.role}:{t.weight:g}·{t.metric!r}{list(t.index)}" for t in self.terms
        )
        return f"StateMetric([{parts}])"

    def __eq__(self, other) -> bool:
        return isinstance(other, StateMetric) and self.to_dict() == other.to_dict()


def as_state_metric(metric: Metric | StateMetric, dim: int) -> StateMetric:
    """A base metric applies to the whole state as one robot term."""
    if isinstance(metric, StateMetric):
        if metric.dim != dim:
            raise ValueError(f"metric: built for {metric.dim}-dim states, demos have {dim}")
        return metric
    if isinstance(metric, Metric):
        return StateMetric([Term("state", tuple(range(dim)), metric, 1.0, "robot")], dim)
    raise ValueError(f"metric: expected a gpi Metric or StateMetric, got {metric!r}")


def metric_from_dict(d: dict) -> Metric | StateMetric:
    """Rebuild a metric from `to_dict()` output (no code is executed)."""
    kind = d.get("type")
    if kind == "state":
        terms = [
            Term(
                name=t["name"],
                index=tuple(t["index"]),
                metric=metric_from_dict(t["metric"]),
                weight=float(t["weight"]),
                role=t["role"],
            )
            for t in d["terms"]
        ]
        return StateMetric(terms, int(d["dim"]))
    if kind not in _BASE:
        raise ValueError(f"metric: unknown type {kind!r}; known: {sorted(_BASE) + ['state']}")
    params = {k: v for k, v in d.items() if k != "type"}
    return _BASE[kind](**params)


def parse_metric_spec(spec: str, dim: int, names: list[str] | None = None) -> StateMetric:
    """A StateMetric from a command-line spec: terms separated by ';', each
    `KIND:COORDS[*WEIGHT][:env]`, e.g. "euclidean:0-2;quaternion:3-6*0.05;euclidean:7-9:env".

    KIND: euclidean, quaternion, angle, axial_angle, cosine; COORDS: indices and
    ranges ("0-2,5", end included) or feature `names` (as the dataset lists them);
    WEIGHT: a number (default 1); ":env": a term that ranks demos only (no pull).
    Coordinates no term names are not compared."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("metric: expected a spec such as 'euclidean:0-1;angle:2'")
    lookup = {n: i for i, n in enumerate(names or [])}
    terms = []
    for j, part in enumerate(p.strip() for p in spec.split(";") if p.strip()):
        fields = part.split(":")
        role = "robot"
        if fields[-1] in _ROLES and len(fields) >= 3:
            role = fields.pop()
        if len(fields) != 2:
            raise ValueError(f"metric: term {part!r}: expected KIND:COORDS[*WEIGHT][:env]")
        kind, coords = fields[0].strip().lower(), fields[1]
        if kind not in _BASE:
            raise ValueError(
                f"metric: term {part!r}: unknown kind {kind!r}; known: {sorted(_BASE)}"
            )
        weight = 1.0
        if "*" in coords:
            coords, w = coords.rsplit("*", 1)
            try:
                weight = float(w)
            except ValueError:
                raise ValueError(f"metric: term {part!r}: weight {w!r} is not a number") from None
        index: list[int] = []
        for tok in (t.strip() for t in coords.split(",") if t.strip()):
            if tok in lookup:
                index.append(lookup[tok])
            elif "-" in tok[1:]:
                a, b = tok.split("-", 1)
                try:
                    index += list(range(int(a), int(b) + 1))
                except ValueError:
                    raise ValueError(f"metric: term {part!r}: bad range {tok!r}") from None
            else:
                try:
                    index.append(int(tok))
                except ValueError:
                    known = f"; names: {names}" if names else ""
                    raise ValueError(f"metric: term {part!r}: {tok!r} is neither an index nor "
                                     f"a feature name{known}") from None  # fmt: skip
        terms.append(Term(f"{kind}{j}", tuple(index), _BASE[kind](), weight, role))
    return StateMetric(terms, dim)
