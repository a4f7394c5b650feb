"""PushT features, frames and action units between gym-pusht and the core (see the package doc).

The adapter is PushT's declaration (spec.toml) acting: the block frame is the declared
SE(2) object frame (`gpi.declared.DeclaredAdapter`): the pusher approaches the block
for the whole demo (it never grasps), so every demo state is in the block's frame."""

from __future__ import annotations

import dataclasses

import numpy as np

from gpi.declared import DeclaredAdapter, Layout
from gpi.flows import compose
from gpi.frames import frame_name, rotate, se2_from_frame, se2_to_frame
from gpi.metrics import Angle, Euclidean, StateMetric, Term
from gpi.spec import FrameDecl, Part, TaskSpec, shipped_declaration

__all__ = ["WORKSPACE", "FRAMES", "rotate", "pusht_metric", "pusht_declaration", "PushTAdapter"]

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


def pusht_declaration(frame: str = "object", state_dim: int = 5) -> TaskSpec:
    """PushT's declaration in `frame` (one of FRAMES; relative-action reads the world
    state), for states [agent(2), block(3)] or, `state_dim` ≠ 5, [agent(2), a latent
    of state_dim − 2] (the pixel policies': no block pose, so the world frame)."""
    frame = frame_name(frame, FRAMES)
    spec = shipped_declaration("gpi.tasks.pusht", "spec.toml")
    changes = {}
    if frame != "object":
        changes["frame"] = FrameDecl(kind="world")
    if state_dim != 5:
        if frame == "object":
            raise ValueError(f"frame: states of {state_dim} coordinates hold no block pose "
                             "(a latent policy's); expected 'world'")  # fmt: skip
        agent = spec.part("agent")
        latent = Part(name="latent", key=agent.key, kind="vector",
                      index=tuple(range(2, int(state_dim))))  # fmt: skip
        changes["state"] = (agent, latent)
        changes["metric"] = ()
    return dataclasses.replace(spec, **changes) if changes else spec


class PushTAdapter(DeclaredAdapter):
    """PushT's declaration (`pusht_declaration`) as a controller's adapter: env states
    (B, 5) → the policy's states in the block frame ("object") or as they are
    ("world", "relative-action"); velocities → target positions in [0, 512]. The
    relative-action frame composes its own flows (the authors' variant, see FRAMES)."""

    def __init__(self, frame: str = "object", state_dim: int = 5):
        self.frame = frame_name(frame, FRAMES)
        spec = pusht_declaration(self.frame, state_dim)
        super().__init__(spec, Layout.indexed(spec))
        # relative-action composes its own flows (progression and attraction live in
        # different frames), from the runtime's κ of the step
        self.needs_query = self.frame == "relative-action"

    def velocity_from_env(self, state: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Env target positions → GPI velocities: in the block frame (object and
        relative-action) or the world's."""
        state = np.asarray(state, dtype=np.float64)
        # not clipped to the workspace first (as `velocities` does a dataset's): a
        # scene moved rigidly keeps its demos' displacements (tests/test_pusht_adapter)
        u = np.asarray(target, dtype=np.float64) - state[..., 0:2]
        if self.frame == "relative-action":
            return rotate(-state[..., 4], u)
        return self._turn(state, u, inverse=True)

    def velocity_to_world(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """A GPI velocity (feature frame) → a world displacement (only rotates; the
        relative-action frame composes world displacements already)."""
        return self.to_common(np.asarray(state, dtype=np.float64), np.asarray(u, np.float64))

    def position_to_world(self, state: np.ndarray, p: np.ndarray) -> np.ndarray:
        """An agent position in features → world pixels: R(θ)p̃ + p_b (object frame)."""
        p = np.asarray(p, dtype=np.float64)
        if self.frame != "object":
            return p
        state = np.asarray(state)
        return se2_from_frame(state[..., 2:4], state[..., 4], p)

    def env_action(self, state: np.ndarray, u: np.ndarray, runtime=None) -> np.ndarray:
        """Target position for the env: agent position + world displacement, in [0, 512]."""
        if self.frame == "relative-action":
            u = self._relative_action(np.asarray(state, dtype=np.float64), runtime)
        return super().env_action(state, u, runtime)

    def _relative_action(self, state: np.ndarray, runtime) -> np.ndarray:
        """Σ_k w_k (R(θ) λ1 u_k + λ2 pull_k): each demo's block-frame action turned by
        the current block angle θ, its attraction as it is (world pixels)."""
        _, prog, attr = runtime.policy.flows(state, runtime.step_flat)
        turned = rotate(state[:, None, 4], prog)
        return compose(runtime.step_weight, turned + attr)

    def curves(self, state: np.ndarray, policy, rows: np.ndarray) -> dict:
        """Demo states' agent paths in the world (in the object frame: carried to the
        current block pose) and in their block's frame."""
        S = np.asarray(policy.demos_.states[rows], np.float64)
        if self.frame == "object":
            return {"world": self.position_to_world(state, S[:, 0:2]), "block": S[:, 0:2]}
        return {"world": S[:, 0:2], "block": se2_to_frame(S[:, 2:4], S[:, 4], S[:, 0:2])}

    def to_dict(self) -> dict:
        return {"frame": self.frame}

    def demos(self, states: list[np.ndarray], targets: list[np.ndarray]):
        """Demo episodes (states, env actions) → (features, velocities) per episode."""
        feats = [self.features(s) for s in states]
        vels = [self.velocity_from_env(s, a) for s, a in zip(states, targets)]
        return feats, vels
