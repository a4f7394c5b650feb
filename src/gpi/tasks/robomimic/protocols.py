"""robomimic's evaluation protocols (robosuite 1.5, protocols.md): rollout horizon 400."""

from __future__ import annotations

from gpi.eval.protocols import Protocol

__all__ = ["ROBOMIMIC_PROTOCOLS"]

ROBOMIMIC_PROTOCOLS = {
    "dp": Protocol("dp", (100000, 100050), max_steps=400, note="50 episodes, DP's count"),
    "tune": Protocol("tune", (300000, 300100), max_steps=400, note="choose presets here only"),
    "heldout": Protocol("heldout", (200000, 200200), max_steps=400, note="final: 200 episodes"),
}
