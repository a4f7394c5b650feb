"""ALOHA sim's evaluation protocols (gym-aloha, protocols.md): 400 steps (LeRobot's),
success = reward 4 at any step."""

from __future__ import annotations

from gpi.eval.protocols import Protocol

__all__ = ["ALOHA_PROTOCOLS"]

ALOHA_PROTOCOLS = {
    "tune": Protocol("tune", (300000, 300050), max_steps=400, note="choose presets here only"),
    "heldout": Protocol("heldout", (200000, 200050), max_steps=400, note="final: 50 episodes"),
}
