"""Pixel encoders: the segmentation-based block pose (appendix C.5)."""

from pathlib import Path

import numpy as np
import pytest

from gpi.encoders.segment import SegmentPoseEstimator, colour_mask

pytest.importorskip("gym_pusht")

from gpi.tasks.pusht import calibrate_segment_encoder, pusht_renders  # noqa: E402

ZARR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pusht"
ZARR = ZARR / "pusht_cchi_v7_replay.zarr"


@pytest.fixture(scope="module")
def estimator():
    return calibrate_segment_encoder(n_images=200, seed=0)


def errors(pred, poses):
    pos = np.linalg.norm(pred[:, :2] - poses[:, :2], axis=1)
    ang = np.abs(np.mod(pred[:, 2] - poses[:, 2] + np.pi, 2 * np.pi) - np.pi)
    return pos, np.degrees(ang)


def test_calibration_finds_the_stem_offset_and_the_axis(estimator):
    # the mask centroid sits along the stem, about 41 px from the body origin
    # (the T's two boxes: 120×30 bar, 30×90 stem); the stem is the major axis
    assert abs(estimator.offset_[0]) < 2 and 38 < estimator.offset_[1] < 44
    assert estimator.symmetry_is_major_


def test_pose_from_unseen_renders_is_accurate_with_no_half_turn_flips(estimator):
    images, poses = pusht_renders(120, seed=1)
    pos, ang = errors(estimator.predict(images), poses)
    # one image pixel is 5.3 workspace px
    assert np.median(pos) < 3 and np.percentile(pos, 95) < 8
    assert np.median(ang) < 2.5 and ang.max() < 20  # the mod-π ambiguity is resolved


@pytest.mark.skipif(not ZARR.exists(), reason="needs ../shared/data/pusht")
def test_pose_on_the_demonstrations_own_images(estimator):
    import zarr

    z = zarr.open(str(ZARR), mode="r")
    idx = np.arange(0, 25650, 211)
    images = np.stack([z["data/img"][i] for i in idx])
    states = z["data/state"][:][idx]
    pos, ang = errors(estimator.predict(images), states[:, 2:5])
    assert np.median(pos) < 4 and np.median(ang) < 3


def test_a_user_segmenter_plugs_in_and_the_estimator_saves_as_json(estimator):
    images, poses = pusht_renders(40, seed=2)
    calls = []

    def segmenter(img):
        calls.append(1)
        return colour_mask(img) > 0.5

    est = SegmentPoseEstimator(segmenter=segmenter).fit(images, poses)
    assert len(calls) == 40
    again = SegmentPoseEstimator.from_dict(estimator.to_dict())
    assert np.array_equal(again.predict(images[:5]), estimator.predict(images[:5]))
    assert est.predict(images[0]).shape == (3,)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="fit: expected images"):
        SegmentPoseEstimator().fit(np.zeros((3, 96, 96)), np.zeros((3, 3)))
    blank = np.full((12, 96, 96, 3), 255, np.uint8)
    with pytest.raises(ValueError, match="usable block mask"):
        SegmentPoseEstimator().fit(blank, np.zeros((12, 3)))
    with pytest.raises(ValueError, match="expected kind 'segment'"):
        SegmentPoseEstimator.from_dict({"kind": "vae"})


def tiny_replay(tmp_path, n=96, episodes=8):
    """A small PushT-like replay buffer of env renders (images, states, episode ends)."""
    import zarr

    images, poses = pusht_renders(n, seed=3)
    path = tmp_path / "tiny.zarr"
    g = zarr.open_group(str(path), mode="w", zarr_format=2)
    data, meta = g.create_group("data"), g.create_group("meta")
    data.create_array("img", data=images.astype(np.float32))
    data.create_array("state", data=np.c_[np.zeros((n, 2)), poses].astype(np.float32))
    ends = np.linspace(n // episodes, n, episodes).astype(np.int64)
    meta.create_array("episode_ends", data=ends)
    return path


def test_pose_training_writes_safe_checkpoints_resumes_and_loads(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("safetensors")
    from gpi.encoders.pose_cnn import PoseConfig, PoseEncoder, train_pose_encoder

    data = tiny_replay(tmp_path)
    cfg = PoseConfig(channels=(8, 8, 8, 8), hidden=(16,), epochs=1, batch_size=16)
    out = tmp_path / "ckpt"
    meta = train_pose_encoder(data, out, cfg, progress=False)
    assert meta["epoch"] == 1 and len(meta["history"]) == 1
    for name in ("model.safetensors", "optimizer.safetensors", "config.json", "loss.png"):
        assert (out / name).exists(), name
    # resume to 3 epochs: the history continues, the loss goes down on this tiny set
    more = PoseConfig(**{**cfg.__dict__, "epochs": 3})
    meta = train_pose_encoder(data, out, more, resume=True, progress=False)
    assert [h["epoch"] for h in meta["history"]] == [1, 2, 3]
    assert meta["history"][-1]["train_loss"] < meta["history"][0]["train_loss"]
    enc = PoseEncoder.load(out)
    images, _ = pusht_renders(3, seed=4)
    assert enc.predict(images).shape == (3, 3) and enc.predict(images[0]).shape == (3,)
    with pytest.raises(ValueError, match="no config.json"):
        PoseEncoder.load(tmp_path)
    with pytest.raises(ValueError, match="no checkpoint to resume"):
        train_pose_encoder(data, tmp_path / "none", cfg, resume=True, progress=False)


def test_the_shipped_pose_head_is_accurate_on_env_renders():
    pytest.importorskip("torch")
    from gpi.tasks.pusht import load_encoder

    enc = load_encoder("pose")
    images, poses = pusht_renders(100, seed=5)
    pos, ang = errors(enc.predict(images), poses)
    # the keypoints head: about 3 px and 1.2 degrees at the dp start states
    assert enc.config.arch == "keypoints"
    assert np.median(pos) < 5 and np.median(ang) < 3
    with pytest.raises(ValueError, match="uint8"):
        enc.predict(images.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(B, 96, 96, 3\)"):
        enc.predict(images[:, :48])


def test_the_keypoints_head_gives_coordinates_and_trains(tmp_path):
    pytest.importorskip("torch")
    import torch

    from gpi.encoders.pose_cnn import PoseConfig, PoseEncoder, _build, train_pose_encoder

    cfg = PoseConfig(arch="keypoints", channels=(8, 8, 4), hidden=(16,), epochs=1, batch_size=16)
    feats = _build(cfg)[0](torch.zeros(2, 3, 96, 96))
    # 4 heatmaps → 4 expected (x, y) positions, inside the image's [-1, 1] square
    assert feats.shape == (2, 8) and float(feats.abs().max()) <= 1.0
    meta = train_pose_encoder(tiny_replay(tmp_path), tmp_path / "kp", cfg, progress=False)
    assert meta["history"][0]["val_loss"] < meta["initial"]["val_loss"]
    assert PoseEncoder.load(tmp_path / "kp").predict(np.zeros((96, 96, 3), np.uint8)).shape == (3,)
