"""Per-step latency and memory of ALOHA's pixel policy (the paper: 7 ms, 140 MB).

Queries are real top-camera frames (240×320) and joints of the encoder's
validation episodes, read from the image dataset it was trained on: where a
rollout's observations lie. One process, batch 1, torch on one thread, after
warm-up calls. The timed call is the runner's: the frame's 2×2 downsampling, the
CNN, GPI's query over [qpos, embedding], the 14 joint targets out; rendering
is not timed. Memory: the CNN's parameters, GPI's demo arrays, and the growth of
the process's resident memory from before the checkpoint is loaded to after the
timed calls (torch's own libraries, loaded before, are not counted).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

from gpi.bench.engine import format_table, timeit_us
from gpi.data.aloha import aloha_episode_files, read_aloha
from gpi.encoders.aloha_action import IMAGE_KEY
from gpi.tasks.aloha.policy import load_pixel_policy, pixel_state
from gpi.training import read_checkpoint

__all__ = ["format_aloha_rows", "run_aloha_pixel_bench"]


def _rss_bytes() -> int:
    """This process's resident memory (Linux /proc; 0 where there is none)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0
    return pages * os.sysconf("SC_PAGE_SIZE")


def _validation_frames(data: str, episodes: list[int], n: int):
    """Up to n (qpos, frame) pairs from the dataset's validation episodes."""

    files = aloha_episode_files(data)
    pairs = []
    for e in episodes:
        ep = read_aloha(files[e], image_keys=(IMAGE_KEY,))
        frames, qpos = ep.extras[IMAGE_KEY][0], ep.observations[0]
        pairs += [(qpos[t], frames[t]) for t in range(len(frames))]
        if len(pairs) >= n:
            break
    return pairs[:n]


def run_aloha_pixel_bench(checkpoints: dict[str, str], data: dict[str, str], calls: int = 400,
                          log=print) -> dict:  # fmt: skip
    """`checkpoints` / `data`: task → action-CNN folder / its image dataset folder."""
    import torch

    torch.set_num_threads(1)
    rows = []

    for task, folder in checkpoints.items():
        record = read_checkpoint(folder, "aloha_action")
        pairs = _validation_frames(data[task], record.get("val_episodes", [0]), calls)
        rss0 = _rss_bytes()  # the frames read, torch imported: what the policy adds
        encoder, policy, demos = load_pixel_policy(task, folder)

        def call(q, frame, encoder=encoder, policy=policy):
            return policy.act(pixel_state(encoder, q, frame))

        policy.reset()
        t = timeit_us(call, pairs, warmup=10)
        t_cnn = timeit_us(encoder.embed, [(f,) for _, f in pairs], warmup=10)
        row = {
            "task": task,
            "n_demo_states": demos.n_steps,
            "horizon": policy.config.gpi.runtime.horizon,
            "act_p50_ms": t["p50"] / 1e3,
            "act_p99_ms": t["p99"] / 1e3,
            "cnn_p50_ms": t_cnn["p50"] / 1e3,
            "cnn_bytes": int(encoder.nbytes),
            "gpi_bytes": int(policy.nbytes),
            "rss_growth_bytes": int(_rss_bytes() - rss0),
        }
        rows.append(row)
        log(format_aloha_rows([row], header=len(rows) == 1))
    return {
        "benchmark": "ALOHA pixel policy latency and memory (protocols.md: latency, batch 1)",
        "machine": f"{platform.platform()}, {os.cpu_count()} cores, one process, one thread",
        "calls": calls,
        "targets": {"act_ms": 7.0, "memory_mb": 140.0},
        "rows": rows,
    }


COLUMNS = [
    ("task", 13, "s", lambda r: r["task"]),
    ("states", 7, "d", lambda r: r["n_demo_states"]),
    ("H", 4, "d", lambda r: r["horizon"]),
    ("act p50 ms", 10, ".2f", lambda r: r["act_p50_ms"]),
    ("act p99 ms", 10, ".2f", lambda r: r["act_p99_ms"]),
    ("CNN p50 ms", 10, ".2f", lambda r: r["cnn_p50_ms"]),
    ("CNN MB", 7, ".1f", lambda r: r["cnn_bytes"] / 1e6),
    ("GPI MB", 7, ".1f", lambda r: r["gpi_bytes"] / 1e6),
    ("RSS +MB", 8, ".1f", lambda r: r["rss_growth_bytes"] / 1e6),
]


def format_aloha_rows(rows: list[dict], header: bool = True) -> str:
    return format_table(rows, COLUMNS, header)
