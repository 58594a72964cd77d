"""The main job: the default pushing reproduction learns as in the seed (slow, ~3-4 min)."""

import json

import numpy as np
import pytest

from experiments import push


@pytest.mark.slow
def test_default_reproduction_learns(tmp_path):
    # the embedded default: 5 seeds x 150 rollouts of 10 s on MJX (the native backend learns
    # the same way: test_box_term_keeps_the_box_pushed below, tests/test_push.py)
    cfg = push.PushConfig()
    assert len(cfg.seeds) >= 5 and cfg.total_rollouts == 150
    push.run(cfg, str(tmp_path), progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    ratio = np.asarray(m["cost_ratio_initial_over_final"])
    # measured on a 2-core CPU (README): MJX ratios 1.6-4.4, mean 2.8; conservative bounds
    assert ratio.mean() > 1.8 and ratio.min() > 1.2, ratio
    v0, v1 = np.mean(m["initial"]["vel_err"]), np.mean(m["final"]["vel_err"])
    assert v1 < 0.9 * v0, (v0, v1)  # velocity error against 0.1 m/s falls
    f0, f1 = np.mean(m["initial"]["f_ext_mean"]), np.mean(m["final"]["f_ext_mean"])
    assert f1 <= f0, (f0, f1)  # the external force does not rise
    assert not any(m["final"]["diverged"])
    for name in ("learning_curve.png", "velocity.png", "ext_force.png", "updates.csv", "traces.csv"):
        assert (tmp_path / name).stat().st_size > 0
    # the seed's cost never mentions the box; whatever the learners did with it is reported
    assert min(m["initial"]["box_travel"]) > 0.3  # the demonstration pushes it ~0.37 m
    assert set(m["seeds_no_longer_pushing_the_box"]) <= set(cfg.seeds)


@pytest.mark.slow
def test_box_term_keeps_the_box_pushed(tmp_path):
    """w_obj = 5e8 (README): every learned policy still delivers the box; native backend, ~25 s.

    Seeds 1 and 2 are two that stop pushing under the seed's cost (README).
    """
    cfg = push.PushConfig(backend="native", w_obj=5e8, seeds=(0, 1, 2))
    push.run(cfg, str(tmp_path), progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    ratio = np.asarray(m["cost_ratio_initial_over_final"])
    assert ratio.min() > 1.3, ratio  # measured 1.84x on average
    assert m["seeds_no_longer_pushing_the_box"] == []
    assert min(m["final"]["box_travel"]) > 0.3, m["final"]["box_travel"]  # measured 0.40 m each
    assert np.mean(m["final"]["vel_err"]) < 0.9 * np.mean(m["initial"]["vel_err"])
