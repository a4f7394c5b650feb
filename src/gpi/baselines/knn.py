"""kNN action regression in the spirit of VINN (Pari et al. 2022): the ablation of GPI.

π(x) = Σ_{j ∈ k nearest demo *states*} softmax(−β d(x, x_j) / unit)_j · u_j

over all demo states pooled (no per-demo curves, so no nearest point on a
curve, no attraction, no composition of demo flows): what GPI adds over it
is measurable with one flag. Same metric and features as GPI; `unit` is the
median distance between consecutive demo states (GPI's distance unit), so β
means the same in both.
"""

from __future__ import annotations

import numpy as np

from gpi.metrics import Euclidean, StateMetric, as_state_metric

__all__ = ["KNNPolicy"]


class KNNPolicy:
    """`fit(episodes of features, episodes of actions)`, then `act_batch(X)`."""

    def __init__(self, k: int = 8, beta: float = 1.0, metric: StateMetric | None = None):
        # parameters only, as given (fit checks them and learns), as scikit-learn's
        # neighbours
        self.k = k
        self.beta = beta
        self.metric = metric

    def __repr__(self) -> str:
        # unchecked: repr works on the parameters fit will refuse
        return f"KNNPolicy(k={self.k!r}, beta={self.beta!r}, metric={self.metric!r})"

    def _check_params(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ValueError(f"k: expected an integer >= 1 neighbours, got {self.k!r}")
        try:
            beta = float(self.beta)
        except (TypeError, ValueError):
            beta = float("nan")
        if not (np.isfinite(beta) and beta >= 0):
            raise ValueError(f"beta: expected a finite number >= 0, got {self.beta!r}")

    def fit(self, features: list[np.ndarray], actions: list[np.ndarray]) -> KNNPolicy:
        self._check_params()
        if len(features) != len(actions) or not features:
            raise ValueError(f"fit: {len(features)} feature and {len(actions)} action episodes")
        X = np.concatenate([np.asarray(f, dtype=np.float64) for f in features])
        U = np.concatenate([np.asarray(a, dtype=np.float64) for a in actions])
        if X.shape[0] != U.shape[0]:
            raise ValueError(f"fit: {X.shape[0]} states but {U.shape[0]} actions")
        self.metric_ = as_state_metric(self.metric or Euclidean(), X.shape[1])
        steps = [self.metric_.distance(f[1:], f[:-1]) for f in features if len(f) > 1]
        self.unit_ = float(np.median(np.concatenate(steps))) if steps else 1.0
        self.unit_ = self.unit_ if self.unit_ > 0 else 1.0
        self.states_, self.actions_ = X, U
        return self

    def kneighbors(self, X: np.ndarray):
        """(distances (B, k), state indices (B, k)), nearest first."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.states_.shape[1]:
            raise ValueError(f"X: expected (B, {self.states_.shape[1]}), got {X.shape}")
        k = min(int(self.k), self.states_.shape[0])
        d = self.metric_.pairwise(X, self.states_)
        idx = np.argpartition(d, k - 1, axis=1)[:, :k]
        dk = np.take_along_axis(d, idx, axis=1)
        order = np.argsort(dk, axis=1, kind="stable")
        return np.take_along_axis(dk, order, axis=1), np.take_along_axis(idx, order, axis=1)

    def act_batch(self, X: np.ndarray) -> np.ndarray:
        d, idx = self.kneighbors(X)
        logits = -float(self.beta) * (d - d[:, :1]) / self.unit_
        w = np.exp(logits)
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("bk,bka->ba", w, self.actions_[idx])

    @property
    def nbytes(self) -> int:
        return int(self.states_.nbytes + self.actions_.nbytes)
