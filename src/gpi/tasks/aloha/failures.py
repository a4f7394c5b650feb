"""ALOHA's failed episodes sorted by cause: the first of the task's reward stages an
episode never reached (transfer-cube: touched, lifted, transferred; insertion:
grasped, contact, inserted), read from the stage flags every ALOHA results file
records (`gpi.tasks.aloha.env.stage_flags`; older files: `make aloha-stages`).

    python -m gpi.tasks.aloha.failures RESULTS.json [RESULTS.json …] --out CAUSES.json
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

from gpi.io import write_json
from gpi.tasks.aloha.env import REWARD_STAGES

__all__ = ["aloha_failure_causes", "failure_cause"]


def failure_cause(task: str, episode: dict) -> str:
    """The first reward stage the episode never reached ("never <stage>")."""
    reached = "started"
    for name, _ in REWARD_STAGES[task]:
        if not episode.get(f"success_{name}"):
            return f"{reached}, never {name}" if reached != "started" else f"never {name}"
        reached = name
    return "every stage, no success flag"


def aloha_failure_causes(results: dict) -> dict:
    """Per failed episode of an ALOHA results dict: its seed and cause; counts per
    cause, in the order of the stages."""
    task = results.get("aloha_task")
    if task not in REWARD_STAGES:
        raise ValueError("results: not an ALOHA results file (no aloha_task)")
    failed = [e for e in results["per_episode"] if not e["success"]]
    missing = [e["seed"] for e in failed if f"success_{REWARD_STAGES[task][0][0]}" not in e]
    if missing:
        raise ValueError(f"results: episodes {missing[:5]} carry no stage flags; "
                         "`make aloha-stages` adds them")  # fmt: skip
    episodes = [{"seed": e["seed"], "cause": failure_cause(task, e)} for e in failed]
    return {"aloha_task": task, "n_episodes": len(results["per_episode"]),
            "n_failed": len(failed),
            "counts": dict(Counter(e["cause"] for e in episodes).most_common()),
            "episodes": episodes}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gpi.tasks.aloha.failures",
                                 description=__doc__.splitlines()[0])  # fmt: skip
    ap.add_argument("results", nargs="+")
    ap.add_argument("--out", default=None, help="write {file: causes} as JSON")
    args = ap.parse_args(argv)
    out = {}
    for path in args.results:
        with open(path) as f:
            out[path] = aloha_failure_causes(json.load(f))
        print(f"{path}: {out[path]['n_failed']} of {out[path]['n_episodes']} failed; "
              f"{json.dumps(out[path]['counts'])}")  # fmt: skip
    if args.out:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
