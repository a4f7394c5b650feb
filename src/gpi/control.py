"""The controller interface every policy under the evaluation harness implements.

A controller is what a task's episode runner steps: it starts episodes for
some of its envs (`reset`, seeded, so that the same seed gives the same
episode whatever the batching) and maps a batch of observations, one row per
env, to a batch of env actions (`act`). GPI (`gpi.tasks.pusht.PushTController`,
`gpi.tasks.adroit.AdroitGPI`), the baselines (`gpi.tasks.pusht.baselines`:
kNN, Diffusion Policy), the Adroit expert (`ExpertController`) and the maze
followers (`gpi.tasks.maze`: GPI on the planned suffix, open-loop replay)
all do; a new policy implements these two methods and every runner can play it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "as_batch"]


@runtime_checkable
class Controller(Protocol):
    def reset(self, seed=None, env_ids=None) -> None:
        """Start new episodes for all envs, or for `env_ids`; `seed`: None, an int,
        or one int per reset env (the policy's own random stream)."""

    def act(self, obs) -> np.ndarray:
        """Env actions (B, m) for observations (B, …) of the B envs."""


def as_batch(obs, width: int) -> tuple[np.ndarray, bool]:
    """(B, width) float64 rows and whether a single observation (width,) was given."""
    x = np.asarray(obs, dtype=np.float64)
    single = x.ndim == 1
    x = x.reshape(-1, width) if single or x.ndim == 2 else x
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"obs: expected ({width},) or (B, {width}), got {np.shape(obs)}")
    return x, single
