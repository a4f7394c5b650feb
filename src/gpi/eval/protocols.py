"""Named evaluation protocols and the seed syntax of `gpi eval` (protocols.md)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Protocol", "PROTOCOLS", "resolve_seeds", "parse_seed_range", "DEMO_SEEDS"]

# The PushT demos were recorded from these initial states (seed = episode index).
DEMO_SEEDS = range(0, 206)


@dataclass(frozen=True)
class Protocol:
    name: str
    seeds: tuple[int, int]  # half-open
    policy_seeds: int = 1
    max_steps: int = 300
    note: str = ""


PROTOCOLS = {
    "dp": Protocol("dp", (100000, 100050), note="Diffusion Policy / LeRobot: 50 episodes"),
    "paper": Protocol("paper", (500, 511), policy_seeds=3, note="the paper's appendix: 11 x 3"),
    "tune": Protocol("tune", (300000, 300100), note="choose presets here only"),
    "heldout": Protocol("heldout", (200000, 200500), note="final claims: 500 episodes"),
}


def parse_seed_range(text: str) -> tuple[int, int]:
    """'A:B' → (A, B), half-open, A < B."""
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"--seeds: expected A:B with integers A < B, got {text!r}") from None
    if a < 0:
        raise ValueError(f"--seeds: seeds are integers >= 0, got {text!r}")
    if not a < b:
        raise ValueError(f"--seeds: expected A < B, got {text!r}")
    return a, b


def resolve_seeds(
    protocol: str | None,
    seeds: str | None = None,
    seed: int | None = None,
    episodes: int | None = None,
    policy_seeds: int | None = None,
) -> tuple[str, tuple[int, int], int, int]:
    """(protocol name, seed range, policy seeds, max steps) from the command-line options.

    An explicit seed option overrides the protocol's seeds and keeps its
    other rules; the run is then named "custom". Without a protocol: dp.
    """
    if protocol is not None and protocol not in PROTOCOLS:
        raise ValueError(f"--protocol: expected one of {sorted(PROTOCOLS)}, got {protocol!r}")
    base = PROTOCOLS[protocol or "dp"]
    name = protocol or "dp"
    if seeds is not None and (seed is not None or episodes is not None):
        raise ValueError("--seeds: give either --seeds A:B or --seed S --episodes N, not both")
    rng = base.seeds
    if seeds is not None:
        rng = parse_seed_range(seeds)
    elif seed is not None or episodes is not None:
        if seed is None or episodes is None:
            raise ValueError("--seed and --episodes go together")
        if episodes < 1:
            raise ValueError(f"--episodes: expected >= 1, got {episodes}")
        rng = (seed, seed + episodes)
    if rng != base.seeds:
        name = "custom"  # the protocol's rules, other seeds
    ps = base.policy_seeds if policy_seeds is None else policy_seeds
    if ps < 1:
        raise ValueError(f"--policy-seeds: expected >= 1, got {ps}")
    return name, rng, ps, base.max_steps
