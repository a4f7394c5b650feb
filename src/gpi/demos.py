"""Demonstrations: episodes of states and actions, validated, stored flat.

Episode i holds states (T_i, n) and actions (T_i, m). States are kept
concatenated (N, n) with `starts`/`ends` offsets so that per-demo reductions
are segment reductions over one array, with no Python loop over demos.

Actions are velocities in the actuated subspace, per sample step: when they are
not given they are forward differences of the actuated coordinates,
u_t = x'_{t+1} - x'_t, with u_{T-1} = 0 (the demo ends there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DemoError", "Demos", "actuated_to_list", "parse_actuated", "real_array"]


class DemoError(ValueError):
    """A demonstration is malformed; the message names the episode and the problem."""


def parse_actuated(actuated, n: int) -> np.ndarray:
    """Indices of the actuated coordinates x' = P(x) among the n state coordinates,
    one per action coordinate.

    `None` means every coordinate is actuated; a slice or a sequence of ints
    selects some. A `None` entry in a sequence marks an action coordinate that
    drives no observed state coordinate (e.g. a joint the observation leaves
    out): it gets no attraction. Returns an int64 array, as given, without
    repeats, with −1 for those entries.
    """
    if actuated is None:
        idx = np.arange(n)
    elif isinstance(actuated, slice):
        idx = np.arange(n)[actuated]
    else:
        items = list(actuated) if np.ndim(actuated) == 1 else actuated
        idx = np.asarray([0 if i is None else i for i in items] if np.ndim(items) == 1 else items)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(
                f"actuated: expected None, a slice or a non-empty list of ints "
                f"(None entries allowed), got {actuated!r}"
            )
        unobserved = np.array([i is None for i in items])
        if unobserved.all():
            raise ValueError(
                f"actuated: every entry is None; at least one action coordinate "
                f"must drive a state coordinate, got {actuated!r}"
            )
        idx = idx.astype(np.int64)
        seen = idx[~unobserved]
        _check_range(seen, n)
        idx[~unobserved] = np.where(seen < 0, seen + n, seen)
        idx[unobserved] = -1
        _check_unique(idx[~unobserved])
        return idx
    if idx.size == 0:
        raise ValueError(f"actuated: selects no coordinate of a {n}-dimensional state")
    _check_unique(idx)
    return idx


def _check_range(idx: np.ndarray, n: int) -> None:
    if idx.min() < -n or idx.max() >= n:
        raise ValueError(
            f"actuated: index out of range for a {n}-dimensional state: {idx.tolist()}"
        )


def _check_unique(idx: np.ndarray) -> None:
    if len(set(idx.tolist())) != idx.size:
        raise ValueError(f"actuated: repeated index in {idx.tolist()}")


def actuated_to_list(actuated: np.ndarray) -> list:
    """A fitted `actuated` array as JSON (−1, "no observed coordinate", as None),
    the form `parse_actuated` reads back."""
    return [None if int(i) < 0 else int(i) for i in actuated]


# the largest integer every float64 holds exactly (2**53 + 1 would become 2**53)
_EXACT_INT = 2**53


def real_array(x, name: str) -> np.ndarray:
    """x as float64, or a ValueError naming `name`: the one array check of every reader
    and of `fit`, `add` and `act`. Refused: complex values (the cast would drop the
    imaginary part without a word), text and other non-numbers, and integers beyond
    2**53 (a float64 would round them: 2**53 + 1 reads as 2**53)."""
    arr = np.asarray(x)
    if arr.dtype.kind == "c":
        raise ValueError(f"{name}: complex values (gpi takes real states and actions)")
    if arr.dtype.kind in "USV":
        raise ValueError(f"{name}: holds {arr.dtype} values, not real numbers")
    if arr.dtype.kind in "iu" and arr.size:
        big = max(abs(int(arr.max())), abs(int(arr.min())))
        if big > _EXACT_INT:
            raise ValueError(
                f"{name}: integers beyond 2**53 (up to {big}); a float64 would round them"
            )
    try:
        out = arr.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not numeric ({exc})") from None
    if arr.dtype.kind == "O" and out.size and np.abs(out).max() > _EXACT_INT:
        # Python ints in an object array: the same rule as an integer array
        ints = [v for v in arr.ravel() if isinstance(v, int) and abs(v) > _EXACT_INT]
        if ints:
            raise ValueError(f"{name}: integers beyond 2**53; a float64 would round them")
    return out


def _as_episode_array(a, i: int, what: str) -> np.ndarray:
    try:
        arr = real_array(a, f"episode {i}: {what}")
    except (TypeError, ValueError) as exc:
        raise DemoError(str(exc)) from None
    if arr.ndim == 1:
        raise DemoError(
            f"episode {i}: {what} must be 2-D (T, dim), got shape {arr.shape}; "
            "reshape a 1-D signal to (T, 1)"
        )
    if arr.ndim != 2:
        raise DemoError(f"episode {i}: {what} must be 2-D (T, dim), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise DemoError(f"episode {i}: {what} contain NaN or inf (first at step {bad})")
    return arr


@dataclass(frozen=True, eq=False)
class Demos:
    """A validated set of demonstrations, stored flat.

    Build with `Demos.from_episodes(states, actions=None, actuated=None)`.

    Attributes:
        states: (N, n) all states, episode after episode.
        actions: (N, m) velocity actions in the actuated subspace, per step.
        starts, ends: (E,) offsets of each episode in the flat arrays (end exclusive).
        actuated: (m,) index of the state coordinate each action coordinate
            drives, −1 where none is observed.
        derived_actions: True when actions were finite differences of the states.
    """

    states: np.ndarray
    actions: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    actuated: np.ndarray
    derived_actions: bool

    @classmethod
    def from_episodes(
        cls,
        states: Sequence[np.ndarray],
        actions: Sequence[np.ndarray] | None = None,
        actuated: Sequence[int | None] | None = None,
    ) -> Demos:
        """Validate episodes and flatten them.

        Args:
            states: list of (T_i, n) arrays, T_i >= 2.
            actions: optional list of (T_i, m) arrays, m = number of actuated
                coordinates; None derives them by forward differences.
            actuated: which state coordinates the actions drive (see `parse_actuated`).
        """
        if isinstance(states, np.ndarray) and states.ndim == 2:
            raise DemoError(
                "states: expected a list of (T_i, n) episodes, got one 2-D array; "
                "wrap a single episode as [states]"
            )
        if len(states) == 0:
            raise DemoError("states: no episodes given")
        eps = [_as_episode_array(s, i, "states") for i, s in enumerate(states)]
        n = eps[0].shape[1]
        for i, s in enumerate(eps):
            if s.shape[1] != n:
                raise DemoError(
                    f"episode {i}: states have {s.shape[1]} coordinates, episode 0 has {n}"
                )
            if s.shape[0] < 2:
                raise DemoError(f"episode {i}: needs at least 2 states, got {s.shape[0]}")
        act_idx = parse_actuated(actuated, n)
        m = act_idx.size
        if actions is None and (act_idx < 0).any():
            raise DemoError(
                "actions: some action coordinates drive no state coordinate (None in "
                "actuated), so they cannot be derived from the states; pass actions"
            )
        if actions is None:
            acts = []
            for s in eps:
                u = np.zeros((s.shape[0], m))
                u[:-1] = np.diff(s[:, act_idx], axis=0)
                acts.append(u)
            derived = True
        else:
            if len(actions) != len(eps):
                raise DemoError(
                    f"actions: {len(actions)} episodes given for {len(eps)} episodes of states"
                )
            acts = [_as_episode_array(a, i, "actions") for i, a in enumerate(actions)]
            for i, (s, a) in enumerate(zip(eps, acts)):
                if a.shape[0] != s.shape[0]:
                    raise DemoError(f"episode {i}: {a.shape[0]} actions for {s.shape[0]} states")
                if a.shape[1] != m:
                    raise DemoError(
                        f"episode {i}: actions have {a.shape[1]} dims, expected {m} "
                        f"(one per actuated coordinate {act_idx.tolist()})"
                    )
            derived = False
        lengths = np.array([s.shape[0] for s in eps], dtype=np.int64)
        ends = np.cumsum(lengths)
        return cls(
            states=np.ascontiguousarray(np.concatenate(eps)),
            actions=np.ascontiguousarray(np.concatenate(acts)),
            starts=ends - lengths,
            ends=ends,
            actuated=act_idx,
            derived_actions=derived,
        )

    @property
    def n_episodes(self) -> int:
        return int(self.ends.size)

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def state_dim(self) -> int:
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def lengths(self) -> np.ndarray:
        return self.ends - self.starts

    @property
    def episode_of(self) -> np.ndarray:
        """(N,) episode index of every flat state."""
        return np.repeat(np.arange(self.n_episodes), self.lengths)

    @property
    def observed(self) -> np.ndarray:
        """(m,) True for action coordinates that drive an observed state coordinate."""
        return self.actuated >= 0

    def project(self, x: np.ndarray) -> np.ndarray:
        """x' = P(x): the actuated coordinates of one state or a batch (..., n);
        NaN for action coordinates with no observed state coordinate."""
        x = np.asarray(x, dtype=np.float64)
        out = x[..., np.maximum(self.actuated, 0)]
        out[..., ~self.observed] = np.nan
        return out

    def episode(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(states, actions) of episode i."""
        s, e = int(self.starts[i]), int(self.ends[i])
        return self.states[s:e], self.actions[s:e]

    def episodes(self) -> list[np.ndarray]:
        return [self.states[s:e] for s, e in zip(self.starts, self.ends)]

    def concat(self, other: Demos) -> Demos:
        """These demos followed by `other` (same dims and actuated coordinates)."""
        if other.state_dim != self.state_dim:
            raise DemoError(
                f"states: new demos have {other.state_dim} coordinates, "
                f"fitted ones {self.state_dim}"
            )
        if not np.array_equal(other.actuated, self.actuated):
            raise DemoError(
                f"actuated: new demos drive {actuated_to_list(other.actuated)}, "
                f"fitted ones {actuated_to_list(self.actuated)}"
            )
        off = self.n_states
        return Demos(
            states=np.concatenate([self.states, other.states]),
            actions=np.concatenate([self.actions, other.actions]),
            starts=np.concatenate([self.starts, other.starts + off]),
            ends=np.concatenate([self.ends, other.ends + off]),
            actuated=self.actuated,
            derived_actions=self.derived_actions and other.derived_actions,
        )
