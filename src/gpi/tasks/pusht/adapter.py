"""PushT features, frames and action units between gym-pusht and the core (see the package doc).

The block frame is `gpi.frames`' SE(2) object frame: the pusher approaches the block
for the whole demo (it never grasps), so every demo state is in the block's frame."""

from __future__ import annotations

import numpy as np

from gpi.control import Adapter
from gpi.flows import compose
from gpi.frames import frame_name, rotate, se2_from_frame, se2_to_frame
from gpi.metrics import Angle, Euclidean, StateMetric, Term

__all__ = ["WORKSPACE", "FRAMES", "rotate", "pusht_metric", "PushTAdapter"]

WORKSPACE = 512.0
# "object": the agent in the block frame (appendix C.1's relative frame); "world": the
# state as it is (the paper's absolute); "relative-action": the authors' released
# code's relative variant, the distance on the world state and only the actions in the
# block frame (progression rotated from κ's block to the current one; the attraction
# toward κ's agent position in world pixels). The older names are read too (`frame_name`)
FRAMES = ("object", "world", "relative-action")


def pusht_metric(w_agent: float = 1.0, w_block: float = 1.0, w_angle: float = 1.0) -> StateMetric:
    """The paper's PushT distance on features [agent(2), block(2), angle]."""
    return StateMetric(
        [
            Term("agent", (0, 1), Euclidean(), w_agent / WORKSPACE, "robot"),
            Term("block", (2, 3), Euclidean(), w_block / WORKSPACE, "env"),
            Term("angle", (4,), Angle(), w_angle / np.pi, "env"),
        ],
        dim=5,
    )


class PushTAdapter(Adapter):
    """Converts env states and actions to GPI features and velocities, and back."""

    def __init__(self, frame: str = "object"):
        self.frame = frame_name(frame, FRAMES)
        # relative-action composes its own flows (progression and attraction live in
        # different frames), from the runtime's κ of the step
        self.needs_query = self.frame == "relative-action"

    def features(self, state: np.ndarray) -> np.ndarray:
        """Env states (..., 5) → GPI features (..., 5)."""
        state = np.asarray(state, dtype=np.float64)
        if self.frame in ("world", "relative-action"):
            return state.copy()
        out = state.copy()
        out[..., 0:2] = se2_to_frame(state[..., 2:4], state[..., 4], state[..., 0:2])
        return out

    def velocity_from_env(self, state: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Env target positions → GPI velocities: in the block frame (object and
        relative-action) or the world's."""
        state = np.asarray(state, dtype=np.float64)
        u = np.asarray(target, dtype=np.float64) - state[..., 0:2]
        return u if self.frame == "world" else rotate(-state[..., 4], u)

    def velocity_to_world(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """A GPI velocity (feature frame) → a world displacement (only rotates; the
        relative-action frame composes world displacements already)."""
        u = np.asarray(u, dtype=np.float64)
        return u if self.frame != "object" else rotate(np.asarray(state)[..., 4], u)

    def position_to_world(self, state: np.ndarray, p: np.ndarray) -> np.ndarray:
        """An agent position in features → world pixels: R(θ)p̃ + p_b (relative)."""
        p = np.asarray(p, dtype=np.float64)
        if self.frame != "object":
            return p
        state = np.asarray(state)
        return se2_from_frame(state[..., 2:4], state[..., 4], p)

    def env_action(self, state: np.ndarray, u: np.ndarray, runtime=None) -> np.ndarray:
        """Target position for the env: agent position + world displacement, in [0, 512]."""
        state = np.asarray(state, dtype=np.float64)
        if self.frame == "relative-action":
            u = self._relative_action(state, runtime)
        target = state[..., 0:2] + self.velocity_to_world(state, u)
        return np.minimum(np.maximum(target, 0.0), WORKSPACE)  # np.clip's bits, 3 µs less

    def _relative_action(self, state: np.ndarray, runtime) -> np.ndarray:
        """Σ_k w_k (R(θ) λ1 u_k + λ2 pull_k): each demo's block-frame action turned by
        the current block angle θ, its attraction as it is (world pixels)."""
        _, prog, attr = runtime.policy.flows(state, runtime.step_flat)
        turned = rotate(state[:, None, 4], prog)
        return compose(runtime.step_weight, turned + attr)

    def world_point(self, state: np.ndarray, point: np.ndarray) -> np.ndarray:
        """A demo point's agent position (features) in world pixels, at env state `state`."""
        return self.position_to_world(state, point[0:2])

    def curves(self, state: np.ndarray, policy, rows: np.ndarray) -> dict:
        """Demo states' agent paths in the world (in the object frame: carried to the
        current block pose) and in their block's frame."""
        S = np.asarray(policy.demos_.states[rows], np.float64)
        if self.frame == "object":
            return {"world": self.position_to_world(state, S[:, 0:2]), "block": S[:, 0:2]}
        return {"world": S[:, 0:2], "block": se2_to_frame(S[:, 2:4], S[:, 4], S[:, 0:2])}

    def to_dict(self) -> dict:
        return {"frame": self.frame}

    # the runtime's action frame (smoothing): world displacements. Features keep the
    # block angle at index 4, so they rotate as the env state does.
    def to_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.velocity_to_world(features, u)

    def from_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        return u if self.frame != "object" else rotate(-np.asarray(features)[..., 4], u)

    def demos(self, states: list[np.ndarray], targets: list[np.ndarray]):
        """Demo episodes (states, env actions) → (features, velocities) per episode."""
        feats = [self.features(s) for s in states]
        vels = [self.velocity_from_env(s, a) for s, a in zip(states, targets)]
        return feats, vels
