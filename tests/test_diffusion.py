"""Baselines in gpi's harness: Diffusion Policy (CNN, state PushT)."""

import json

import numpy as np
import pytest

from gpi.data.pusht import load_pusht_lowdim

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from gpi.baselines.diffusion import (  # noqa: E402
    DiffusionPolicy,
    DPConfig,
    _build,
    dp_observation,
    train_diffusion_policy,
    training_windows,
)

TINY = dict(epochs=1, batch_size=32, val_fraction=0.3, warmup_steps=5)


def test_unet_maps_a_noisy_chunk_to_a_chunk_of_the_same_shape():
    cfg = DPConfig()
    net = _build(cfg)
    out = net(torch.randn(3, 16, 2), torch.tensor([0, 50, 99]), torch.randn(3, 12))
    assert out.shape == (3, 16, 2)
    # the published size is ~65M parameters, the small one ~4.5M
    assert 60e6 < sum(p.numel() for p in _build(DPConfig.paper()).parameters()) < 70e6
    assert 4e6 < sum(p.numel() for p in net.parameters()) < 5e6


def test_training_windows_pad_with_the_episode_ends():
    w = training_windows(np.array([3, 7]), DPConfig(pred_horizon=4, action_horizon=2))
    assert w.tolist()[:4] == [[0, 0, 1, 2], [0, 1, 2, 2], [1, 2, 2, 2], [3, 3, 4, 5]]
    assert len(w) == 7  # one window per step, the step as its last observation


def test_one_training_step_reduces_the_loss_on_a_tiny_batch():
    cfg = DPConfig()
    torch.manual_seed(0)
    net = _build(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    x, t, obs = torch.randn(8, 16, 2), torch.randint(0, 100, (8,)), torch.randn(8, 12)
    target = torch.randn(8, 16, 2)
    losses = []
    for _ in range(2):
        loss = torch.nn.functional.mse_loss(net(x, t, obs), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[1] < losses[0]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    states, targets = load_pusht_lowdim()
    out = tmp_path_factory.mktemp("dp")
    meta = train_diffusion_policy(states[:4], targets[:4], out, DPConfig(**TINY), progress=False)
    return out, meta


def test_checkpoint_is_safe_and_samples_stay_in_range(tiny_checkpoint):
    out, meta = tiny_checkpoint
    for name in ("model.safetensors", "optimizer.safetensors", "config.json", "loss.png"):
        assert (out / name).exists(), name
    assert meta["history"][0]["val_loss"] < meta["initial"]["val_loss"]
    states, _ = load_pusht_lowdim()
    window = dp_observation(states[0][:2])[None]
    lo = np.array(meta["action_norm"]["lo"])
    hi = np.array(meta["action_norm"]["hi"])
    for sampler in ("ddim10", "ddpm100"):
        dp = DiffusionPolicy.load(out, sampler, seed=3)
        chunk = dp.plan(window)
        assert chunk.shape == (1, 16, 2)
        # the samplers clip to [-1, 1] in normalised units: inside the demos' action box
        assert np.all(chunk >= lo - 1e-6) and np.all(chunk <= hi + 1e-6)
        # save → load → the same actions for the same noise
        again = DiffusionPolicy.load(out, sampler, seed=3).plan(window)
        np.testing.assert_allclose(again, chunk, atol=1e-5)
    with pytest.raises(ValueError, match=r"obs_windows: expected \(B, 2, 6\)"):
        dp.plan(window[:, :1])
    with pytest.raises(ValueError, match="sampler"):
        DiffusionPolicy.load(out, "ddim5")


def test_resume_continues_the_record(tiny_checkpoint, tmp_path):
    import shutil

    out, _ = tiny_checkpoint
    copy = tmp_path / "dp"
    shutil.copytree(out, copy)
    states, targets = load_pusht_lowdim()
    meta = train_diffusion_policy(
        states[:4],
        targets[:4],
        copy,
        DPConfig(**{**TINY, "epochs": 2}),
        resume=True,
        progress=False,
    )
    assert [h["epoch"] for h in meta["history"]] == [1, 2]


def test_a_two_episode_eval_of_a_one_epoch_checkpoint_writes_results(tiny_checkpoint, tmp_path):
    pytest.importorskip("gym_pusht")
    from gpi.cli import main

    out, _ = tiny_checkpoint
    res = tmp_path / "results.json"
    argv = [
        "eval",
        "pusht",
        "--policy",
        "dp",
        "--checkpoint",
        str(out),
        "--seed",
        "100000",
        "--episodes",
        "2",
        "--max-steps",
        "20",
        "--workers",
        "1",
        "--out",
        str(res),
        "--quiet",
    ]
    assert main(argv) == 0
    r = json.loads(res.read_text())
    assert r["n_episodes"] == 2 and r["policy"]["name"] == "dp-ddim10-small"
    assert all(e["steps"] == 20 for e in r["per_episode"])
    assert r["policy"]["parameters"] > 4e6
    # one planning call per 8 executed steps: the latency counts planning calls only
    from gpi.tasks.pusht import PUSHT_PRESETS
    from gpi.tasks.pusht.runner import PushTEpisodeRunner

    spec = {"policy": "dp", "checkpoint": str(out), "sampler": "ddim10", "obs": "state"}
    runner = PushTEpisodeRunner({**spec, "config": PUSHT_PRESETS["tuned"].to_dict(), "envs": 1})
    batch = runner.run_batch([(100000, 0, None)], 20)
    assert len(batch["call_us"]) == 2  # plans at steps 0, 8, 16; the first is not timed


def test_bench_compare_rows_ratios_and_report(tiny_checkpoint, tmp_path):
    from gpi.bench.compare import run_compare
    from gpi.eval.report import COMPARE_BEGIN, COMPARE_END, write_report
    from gpi.io import write_json

    out, _ = tiny_checkpoint
    r = run_compare(
        dp_checkpoint=str(out), calls=5, dp_calls=2, log=lambda *_: None, sizes=("small",)
    )
    names = [row["policy"] for row in r["rows"]]
    assert names == ["gpi", "knn", "dp-ddim10-small", "dp-ddpm100-small"]
    for row in r["rows"]:
        assert {"p50", "p99", "per_step_p50"} <= set(row["latency_us"])
        assert {
            "policy_bytes",
            "parameters",
            "avg_max_reward",
            "pc_success",
            "train_seconds",
        } <= set(row)
    dp = r["rows"][2]
    # one DP call plans 8 steps; the ratio is DP over GPI from this run
    assert dp["latency_us"]["per_step_p50"] == pytest.approx(dp["latency_us"]["p50"] / 8)
    ratio = r["ratios"]["dp-ddim10-small/gpi"]
    assert ratio["latency_p50"] == pytest.approx(
        dp["latency_us"]["p50"] / r["rows"][0]["latency_us"]["p50"]
    )
    assert dp["parameters"] > 4e6 and dp["train_seconds"] is not None
    path = tmp_path / "compare.json"
    write_json(path, r)
    readme = tmp_path / "README.md"
    from gpi.eval.report import README_BEGIN, README_END

    readme.write_text(f"{README_BEGIN}\n{README_END}\n{COMPARE_BEGIN}\nold\n{COMPARE_END}\n")
    res = tmp_path / "res.json"
    write_json(res, json.loads((tmp_path / "compare.json").read_text()) and _tiny_result())
    write_report([res], out=tmp_path / "r.md", readme=readme, compare=path)
    text = readme.read_text()
    assert "dp-ddim10-small/gpi" in text and "old" not in text
    assert "GPI beside Diffusion Policy" in (tmp_path / "r.md").read_text()


def _tiny_result():
    return {
        "task": "pusht",
        "protocol": "custom",
        "seeds": [0, 1],
        "policy_seeds": 1,
        "n_episodes": 1,
        "per_episode": [{"seed": 0, "max_reward": 0.5, "success": False}],
        "avg_max_reward": 0.5,
        "avg_max_reward_ci95": [0.5, 0.5],
        "pc_success": 0.0,
        "pc_success_ci95": [0.0, 0.0],
        "latency_us": {"p50": 10.0},
        "policy_bytes": 1,
        "policy": {
            "obs": "state",
            "config": {
                "frame": "relative",
                "k": 3,
                "beta": 1.0,
                "lambda1": 1.0,
                "lambda2": 1.0,
                "projection": "curve",
                "w_agent": 1.0,
                "w_block": 1.0,
                "w_angle": 1.0,
                "runtime": {"horizon": 1},
            },
        },
    }


@pytest.mark.parametrize("sampler", ["ddim10", "ddpm100"])
def test_a_plan_draws_all_its_noise_from_the_generator_it_is_given(sampler):
    """The initial noise too: with the same seeded generator a plan is the same whatever
    the policy's own generator has drawn, so each env's episodes depend on its seed
    alone (before: the initial noise came from the policy's own generator)."""
    dp = DiffusionPolicy.untrained(DPConfig(obs_dim=5, action_dim=2), sampler=sampler)
    obs = np.random.default_rng(0).normal(0, 1, (2, dp.config.obs_horizon, 5))
    first = dp.plan(obs, generator=torch.Generator().manual_seed(5))
    torch.randn(7, generator=dp.generator)  # the policy's own stream moves on
    again = dp.plan(obs, generator=torch.Generator().manual_seed(5))
    np.testing.assert_array_equal(first, again)
