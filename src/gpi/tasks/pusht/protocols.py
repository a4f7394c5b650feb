"""PushT's evaluation protocols (protocols.md) and the seeds its demonstrations came from."""

from __future__ import annotations

from gpi.eval.protocols import Protocol

__all__ = ["DEMO_SEEDS", "PUSHT_PROTOCOLS"]

# The PushT demos were recorded from these initial states (seed = episode index).
DEMO_SEEDS = range(0, 206)

PUSHT_PROTOCOLS = {
    "dp": Protocol("dp", (100000, 100050), note="Diffusion Policy / LeRobot: 50 episodes"),
    "paper": Protocol("paper", (500, 511), policy_seeds=3, note="the paper's appendix: 11 x 3"),
    "tune": Protocol("tune", (300000, 300100), note="choose presets here only"),
    "heldout": Protocol("heldout", (200000, 200500), note="final claims: 500 episodes"),
    "study": Protocol("study", (400000, 401000), note="ablation studies: the first N per point"),
    "lerobot": Protocol(
        "lerobot",
        (1000, 1050),
        reset="env",
        note="lerobot-eval's defaults: seed 1000, 50 episodes, reset(seed=s)",
    ),
}
