"""Baselines in gpi's harness: kNN (VINN-like), GPI's ablation."""

import json

import numpy as np
import pytest

from gpi.baselines.knn import KNNPolicy


def test_knn_is_the_softmax_average_of_the_nearest_states_actions():
    X = [np.array([[0.0], [1.0], [2.0]]), np.array([[10.0], [11.0]])]
    U = [np.array([[1.0], [1.0], [1.0]]), np.array([[-1.0], [-1.0]])]
    knn = KNNPolicy(k=2, beta=0.0).fit(X, U)  # β = 0: plain mean of the k nearest
    d, idx = knn.kneighbors(np.array([[10.2]]))
    assert idx[0].tolist() == [3, 4] and d[0, 0] == pytest.approx(0.2)
    np.testing.assert_allclose(knn.act_batch(np.array([[10.2], [0.9]])), [[-1.0], [1.0]])
    # a large β keeps only the nearest state: no curve, no attraction, pooled over demos
    sharp = KNNPolicy(k=5, beta=1e3).fit(X, U)
    np.testing.assert_allclose(sharp.act_batch(np.array([[6.1]])), [[-1.0]], atol=1e-9)
    with pytest.raises(ValueError, match="k: expected"):
        KNNPolicy(k=0).fit(X, U)  # stored by the constructor, checked by fit
    with pytest.raises(ValueError, match=r"X: expected \(B, 1\)"):
        knn.act_batch(np.zeros((1, 3)))


def test_knn_runs_in_the_harness_one_flag_away(tmp_path):
    pytest.importorskip("gym_pusht")
    from gpi.cli import main

    res = tmp_path / "knn.json"
    argv = [
        "eval",
        "pusht",
        "--policy",
        "knn",
        "--seed",
        "100000",
        "--episodes",
        "2",
        "--max-steps",
        "10",
        "--workers",
        "1",
        "--out",
        str(res),
        "--quiet",
    ]
    assert main(argv) == 0
    r = json.loads(res.read_text())
    assert r["policy"]["name"] == "knn" and r["policy"]["params"]["k"] == 3
