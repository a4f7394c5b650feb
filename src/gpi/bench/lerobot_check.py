"""`make lerobot-check`: GPI in `lerobot-eval` beside `gpi eval pusht --protocol lerobot`.

Both play PushT on seeds 1000 … 1049 with gym-pusht's own reset (lerobot-eval's
defaults; protocols.md, "lerobot"). This reads lerobot-eval's eval_info.json and
gpi's results JSON per observation type, prints them side by side, episode by
episode, and writes the table as JSON.

    python -m gpi.bench.lerobot_check --pair state out/lerobot_eval/state/eval_info.json \
        results/pusht_lerobot_state.json --pair pixels … --json results/lerobot_check.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gpi.io import write_json


def compare(lerobot_info: dict, gpi_result: dict) -> dict:
    m = lerobot_info["per_task"][0]["metrics"]
    lr_success = np.asarray(m["successes"], bool)
    lr_reward = np.asarray(m["max_rewards"], float)
    eps = gpi_result["per_episode"]
    n = min(len(lr_success), len(eps))
    g_success = np.array([e["success"] for e in eps[:n]], bool)
    g_reward = np.array([e["max_reward"] for e in eps[:n]], float)
    return {
        "episodes": n,
        "seeds": [eps[0]["seed"], eps[n - 1]["seed"] + 1],
        "lerobot_eval": {
            "pc_success": 100.0 * lr_success[:n].mean(),
            "avg_max_reward": float(lr_reward[:n].mean()),
        },
        "gpi_eval": {
            "pc_success": 100.0 * g_success.mean(),
            "avg_max_reward": float(g_reward.mean()),
        },
        "same_success": int((lr_success[:n] == g_success).sum()),
        "max_abs_reward_diff": float(np.abs(lr_reward[:n] - g_reward).max()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--pair",
        nargs=3,
        action="append",
        required=True,
        metavar=("NAME", "EVAL_INFO", "GPI_RESULT"),
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = {}
    print(
        f"{'obs':<8} {'episodes':>8}  {'lerobot-eval success / reward':>30}  "
        f"{'gpi eval success / reward':>26}  {'same outcome':>12}  {'max |Δ reward|':>14}"
    )
    for name, info, result in args.pair:
        with open(info) as f, open(result) as g:
            r = compare(json.load(f), json.load(g))
        rows[name] = r
        a, b = r["lerobot_eval"], r["gpi_eval"]
        print(
            f"{name:<8} {r['episodes']:>8}  {a['pc_success']:>20.1f}% / {a['avg_max_reward']:.3f}"
            f"  {b['pc_success']:>16.1f}% / {b['avg_max_reward']:.3f}"
            f"  {r['same_success']:>8}/{r['episodes']}  {r['max_abs_reward_diff']:>14.4f}"
        )
    if args.json:
        write_json(args.json, {"protocol": "lerobot", "rows": rows})
        print(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
