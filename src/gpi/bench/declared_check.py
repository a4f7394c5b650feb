"""`make declared-check`: the benchmarks through their declarations, episode by episode.

Each pair is (name, the declared run's results, the task command's or the committed
results): `gpi eval env:ENV_ID --policy-file F` with F fitted by `gpi fit --data
LEROBOT_DIR --spec tasks/<task>/….toml` on the task's demos converted by `gpi data
convert --to lerobot`, beside `gpi eval TASK` on the same seeds. Per pair: the
episodes compared (the seeds both ran), their success rates, how many end the same
(success), how many are identical (success, steps, and the max reward where both
envs report one: robomimic's task command records none), and the largest
max-reward difference.

    python -m gpi.bench.declared_check --pair can CAN_ENV.json results/robomimic_can_gpi.json \
        … --json results/declared_check.json
"""

from __future__ import annotations

import argparse
import json

from gpi.io import write_json

__all__ = ["compare_runs"]


def _key(e: dict) -> tuple:
    return (e["seed"], e.get("policy_seed", 0))


def compare_runs(declared: dict, reference: dict) -> dict:
    """Episode by episode on the (seed, policy seed) pairs both results hold."""
    ref = {_key(e): e for e in reference["per_episode"]}
    pairs = [(e, ref[_key(e)]) for e in declared["per_episode"] if _key(e) in ref]
    if not pairs:
        raise ValueError("the two results files share no episode")
    same = sum(a["success"] == b["success"] for a, b in pairs)

    def same_episode(a: dict, b: dict) -> bool:  # max reward where both envs report one
        rewards = a.get("max_reward") is None or b.get("max_reward") is None
        return (
            a["success"] == b["success"]
            and a["steps"] == b["steps"]
            and (rewards or a["max_reward"] == b["max_reward"])
        )

    identical = sum(same_episode(a, b) for a, b in pairs)
    rewards = [abs(a["max_reward"] - b["max_reward"]) for a, b in pairs
               if a.get("max_reward") is not None and b.get("max_reward") is not None]  # fmt: skip
    n = len(pairs)
    return {
        "episodes": n,
        "seeds": [pairs[0][0]["seed"], pairs[-1][0]["seed"] + 1],
        "declared": {
            "task": declared["task"],
            "pc_success": 100.0 * sum(a["success"] for a, _ in pairs) / n,
        },  # fmt: skip
        "reference": {
            "task": reference["task"],
            "pc_success": 100.0 * sum(b["success"] for _, b in pairs) / n,
        },  # fmt: skip
        "same_success": same,
        "identical": identical,
        "max_abs_reward_diff": max(rewards) if rewards else None,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pair", nargs=3, action="append", required=True,
                    metavar=("NAME", "DECLARED", "REFERENCE"))  # fmt: skip
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = {}
    for name, a, b in args.pair:
        with open(a) as fa, open(b) as fb:
            rows[name] = {"declared_file": a, "reference_file": b,
                          **compare_runs(json.load(fa), json.load(fb))}  # fmt: skip
    print(f"{'pair':<22} {'episodes':>8} {'declared':>9} {'reference':>9} {'same':>6} "
          f"{'identical':>9}")  # fmt: skip
    for name, r in rows.items():
        print(f"{name:<22} {r['episodes']:>8} {r['declared']['pc_success']:>8.1f}% "
              f"{r['reference']['pc_success']:>8.1f}% {r['same_success']:>6} "
              f"{r['identical']:>9}")  # fmt: skip
    if args.json:
        write_json(args.json, {"rows": rows})
        print(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
