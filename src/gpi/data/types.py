"""The types every demonstration reader shares: `DemoSet` (what a reader returns),
`DataError` (what every reader raises for damaged or unreadable data), `reads_data`
(the guard every reader is defined under) and the split of flat per-step arrays
into episodes."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np

from gpi.demos import real_array

__all__ = ["DataError", "DemoSet", "damaged", "reads_data", "split_episodes", "step_array"]


class DataError(ValueError):
    """Damaged, inconsistent or unreadable data: the message names the file, and where
    it can, the episode and the key. Every reader raises this type and no other for
    what is in the file (`gpi` prints it as one line, exit code 2)."""


def damaged(where, what: str, exc: BaseException) -> DataError:
    """The DataError for a library's exception while reading `where`: "WHERE: WHAT
    (Type: message)"."""
    return DataError(f"{where}: {what} ({type(exc).__name__}: {str(exc) or type(exc).__name__})")


def reads_data(format: str):
    """Define a reader under this guard: whatever the file makes the reader's libraries
    raise (h5py's OSError, a KeyError of a missing key, a TypeError of a list where a
    table was expected, numpy's conversion errors, …) becomes a `DataError` naming the
    file and the format; a missing optional dependency (ImportError) stays what it is."""

    def wrap(read):
        @functools.wraps(read)
        def guarded(path, *args, **kwargs):
            try:
                return read(path, *args, **kwargs)
            except (DataError, ImportError, NameError, AssertionError, NotImplementedError):
                raise  # the first two as they are; the others are gpi's own bugs
            except Exception as exc:  # noqa: BLE001 - any failure here is the file's
                if not isinstance(exc, ValueError):
                    raise damaged(path, f"damaged or unreadable {format} data", exc) from exc
                text = str(exc) or type(exc).__name__
                if type(exc) is not ValueError:
                    text = f"{type(exc).__name__}: {text}"
                if str(path) not in text:
                    text = f"{path}: {text}"
                raise DataError(text) from exc

        return guarded

    return wrap


@dataclass(frozen=True)
class DemoSet:
    """Demonstrations as a file holds them, split into episodes."""

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    format: str
    path: str
    extras: dict[str, list[np.ndarray]] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.observations) != len(self.actions) or not self.observations:
            raise DataError(
                f"{self.path}: {len(self.observations)} observation and {len(self.actions)} "
                "action episodes (expected the same number, at least one)"
            )
        for i, (o, a) in enumerate(zip(self.observations, self.actions)):
            if len(o) != len(a):
                raise DataError(
                    f"{self.path}: episode {i}: {len(o)} observations, {len(a)} actions"
                )

    @property
    def n_episodes(self) -> int:
        return len(self.observations)

    @property
    def n_steps(self) -> int:
        return int(sum(len(o) for o in self.observations))

    def tagged(self, task: str, *keys: str):
        """`info[keys[0]]` of demos a task wrote (`info["task"] == task`, with every key
        in `keys`), or a ValueError naming the file."""
        if self.info.get("task") != task or any(k not in self.info for k in keys):
            raise ValueError(f"{self.path}: not a {task} demonstration file")
        return self.info[keys[0]]

    def head(self, n: int, per_episode: tuple[str, ...] = ()) -> DemoSet:
        """The first `n` episodes: their observations, actions and extras, and the
        first `n` values of the `per_episode` keys of `info` (the rest of `info` is
        kept as it is)."""
        if not 1 <= n <= self.n_episodes:
            raise ValueError(f"n: expected 1..{self.n_episodes}, got {n}")
        info = dict(self.info)
        for key in per_episode:
            if key in info:
                info[key] = info[key][:n]
        return replace(
            self,
            observations=self.observations[:n],
            actions=self.actions[:n],
            extras={k: v[:n] for k, v in self.extras.items()},
            info=info,
        )


def step_array(v, where: str) -> np.ndarray:
    """A per-step numeric array (T, …) as float64, or a DataError naming `where`: a
    scalar has no steps, and the rest is the one array check (`gpi.demos.real_array`:
    strings, objects, complex numbers and integers beyond 2**53 are refused, not cast)."""
    a = np.asarray(v)
    if a.ndim == 0:
        raise DataError(f"{where} is a scalar, not one row per step")
    if a.dtype.kind not in "biuf":
        raise DataError(f"{where} holds {a.dtype} values, not real numbers")
    try:
        return real_array(a, where)
    except ValueError as exc:
        raise DataError(str(exc)) from None


def split_episodes(arr: np.ndarray, ends: np.ndarray) -> list[np.ndarray]:
    """A flat per-step array split at the episodes' exclusive `ends`."""
    return np.split(arr, ends[:-1])
