"""The harness's executors: the same seeds give the same per-episode results in this
process, in a process pool, on a local Ray, and on a Ray cluster joined by address."""

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gpi.cli import main
from gpi.eval.harness import check_executor, evaluate
from gpi.tasks.pusht import PUSHT_PRESETS

ray = pytest.importorskip("ray")

SEEDS = (100000, 100006)


def _spec():
    return {"config": PUSHT_PRESETS["human"].to_dict()}  # `gpi eval pusht --demos human`'s


@pytest.fixture(scope="module")
def local_results():
    return evaluate("pusht", _spec(), SEEDS, max_steps=60, workers=1, progress=False)


def test_process_pool_and_local_ray_give_the_same_episodes(local_results):
    pool = evaluate("pusht", _spec(), SEEDS, max_steps=60, workers=2, progress=False)
    assert pool["per_episode"] == local_results["per_episode"]
    try:
        on_ray = evaluate(
            "pusht", _spec(), SEEDS, max_steps=60, workers=2, progress=False, executor="ray"
        )
    finally:
        ray.shutdown()
    assert on_ray["per_episode"] == local_results["per_episode"]
    assert on_ray["latency_us"]["executor"] == "ray"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_address_joins_a_ray_head_started_on_the_loopback(local_results, tmp_path):
    ray_cli = Path(sys.executable).with_name("ray")
    if not ray_cli.exists():
        pytest.skip("the ray command is not installed beside this python")
    env = dict(os.environ)
    # Ray >= 2.5x authenticates with a token: one of our own, for the head and client
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    env["RAY_AUTH_TOKEN_PATH"] = str(token)
    port = _free_port()
    temp = Path("/tmp") / f"gpi-ray-{secrets.token_hex(3)}"  # short: Ray's socket paths
    start = [
        str(ray_cli), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
        "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
        f"--temp-dir={temp}",
    ]  # fmt: skip
    subprocess.run(start, env=env, check=True, capture_output=True, timeout=120)
    try:
        out = tmp_path / "ray.json"
        cmd = [
            sys.executable, "-m", "gpi.cli", "eval", "pusht", "--demos", "human",
            "--seeds", f"{SEEDS[0]}:{SEEDS[1]}",
            "--max-steps", "60", "--executor", "ray", "--address", f"127.0.0.1:{port}",
            "--workers", "2", "--out", str(out), "--quiet",
        ]  # fmt: skip
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        got = json.loads(out.read_text())
        assert got["per_episode"] == local_results["per_episode"]
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], env=env, capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)


def test_executor_options_are_checked_before_any_episode(tmp_path, capsys):
    with pytest.raises(ValueError, match="executor: expected one of"):
        check_executor("dask")
    with pytest.raises(ValueError, match="only with the ray executor"):
        check_executor("local", "127.0.0.1:6379")
    for task in ("pusht", "maze", "adroit"):
        extra = {"maze": ["--maze", "umaze"], "adroit": ["--task", "door"]}.get(task, [])
        args = ["eval", task, *extra, "--executor", "spark"]
        with pytest.raises(SystemExit):
            main(args)
        assert "invalid choice" in capsys.readouterr().err
