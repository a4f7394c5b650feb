"""Adroit's evaluation seeds (protocols.md's custom rule, `gpi eval adroit`'s default):
1,000,000 … 1,000,099, far above any generation seed; the env's 200-step limit."""

from __future__ import annotations

from gpi.eval.protocols import Protocol

__all__ = ["ADROIT_PROTOCOLS"]

ADROIT_PROTOCOLS = {
    "eval": Protocol(
        "eval",
        (1_000_000, 1_000_100),
        max_steps=200,
        reset="env",
        note="gpi eval adroit's default seeds: 100 episodes",
    ),  # fmt: skip
}
