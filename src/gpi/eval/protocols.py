"""What every task's evaluation protocols share (protocols.md): the `Protocol` record,
the seed syntax of `gpi eval`, and the seeds reserved for generated demonstrations.
Each task's table of protocols lives with the task (`gpi.tasks.pusht.protocols`,
`gpi.tasks.robomimic.protocols`, `gpi.tasks.aloha.protocols`)."""

from __future__ import annotations

import sys
from dataclasses import dataclass

__all__ = [
    "Protocol",
    "resolve_seeds",
    "parse_seed_range",
    "GENERATION_SEEDS",
    "check_generation_seeds",
    "check_demo_seed_overlap",
]

# Seeds reserved for demonstrations a policy or scripted expert generates, per task
# (protocols.md): never an evaluation seed.
GENERATION_SEEDS = {
    "pusht": range(10_000_000, 11_000_000),
    "robomimic": range(11_000_000, 12_000_000),
    "aloha": range(12_000_000, 13_000_000),
}


def check_generation_seeds(task: str, seeds: tuple[int, int]) -> None:
    """Raise unless seeds A:B lie in the task's reserved generation range."""
    reserved = GENERATION_SEEDS[task]
    a, b = seeds
    if not (reserved.start <= a < b <= reserved.stop):
        raise ValueError(
            f"--seeds {a}:{b}: generated {task} demonstrations use the reserved seeds "
            f"{reserved.start}:{reserved.stop} (protocols.md), never evaluation seeds"
        )


@dataclass(frozen=True)
class Protocol:
    name: str
    seeds: tuple[int, int]  # half-open
    policy_seeds: int = 1
    max_steps: int = 300
    note: str = ""
    # how an episode seed sets PushT's initial state: "dp" — Diffusion Policy's legacy
    # rule, passed in as reset_to_state; "env" — gym-pusht's own generator,
    # env.reset(seed=s), as lerobot-eval resets it (protocols.md)
    reset: str = "dp"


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


# one run keeps a record per episode in memory and in its results file
MAX_EPISODES = 1_000_000


def resolve_seeds(
    protocols: dict[str, Protocol],
    protocol: str | None,
    seeds: str | None = None,
    seed: int | None = None,
    episodes: int | None = None,
    policy_seeds: int | None = None,
) -> tuple[str, tuple[int, int], int, int]:
    """(protocol name, seed range, policy seeds, max steps) from the command-line options,
    under the task's table `protocols`.

    An explicit seed option overrides the protocol's seeds and keeps its
    other rules; the run is then named "custom". Without a protocol: the table's
    first (dp where the task has it).
    """
    table = protocols
    if protocol is not None and protocol not in table:
        raise ValueError(f"--protocol: expected one of {sorted(table)}, got {protocol!r}")
    name = protocol or next(iter(table))
    base = table[name]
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
        if protocol is not None:  # asked for by name: say what the results will be named
            print(f"note: --protocol {protocol} with seeds {rng[0]}:{rng[1]} (its own are "
                  f"{base.seeds[0]}:{base.seeds[1]}): its rules, recorded as protocol "
                  "'custom'", file=sys.stderr)  # fmt: skip
        name = "custom"  # the protocol's rules, other seeds
    ps = base.policy_seeds if policy_seeds is None else policy_seeds
    if ps < 1:
        raise ValueError(f"--policy-seeds: expected >= 1, got {ps}")
    if (rng[1] - rng[0]) * ps > MAX_EPISODES:
        raise ValueError(
            f"seeds {rng[0]}:{rng[1]} × {ps} policy seeds: {(rng[1] - rng[0]) * ps:,} "
            f"episodes, more than one run holds ({MAX_EPISODES:,}: a record per episode)"
        )
    return name, rng, ps, base.max_steps


def check_demo_seed_overlap(seeds: tuple[int, int], demo_seeds) -> None:
    """Refuse evaluation seeds A:B that overlap the range the demos came from."""
    a, b = seeds
    if demo_seeds is not None and a < demo_seeds[1] and demo_seeds[0] < b:
        raise ValueError(
            f"seeds: evaluation seeds {a}:{b} overlap the seeds the demos were generated "
            f"from ({demo_seeds[0]}:{demo_seeds[1]}); evaluate on other seeds"
        )
