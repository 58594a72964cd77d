"""The main job: the default pushing reproduction learns as in the seed (slow, ~3-4 min)."""

import json

import numpy as np
import pytest

from experiments import push


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mjx", "native"])
def test_default_reproduction_learns(tmp_path, backend):
    # the embedded default: 5 seeds x 150 rollouts of 10 s (MJX); native: same learners on MuJoCo C
    cfg = push.PushConfig(backend=backend)
    assert len(cfg.seeds) >= 5 and cfg.total_rollouts == 150
    push.run(cfg, str(tmp_path), progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    ratio = np.asarray(m["cost_ratio_initial_over_final"])
    # measured on a 2-core CPU (README): MJX ratios 1.6-4.4, mean 2.8; native mean 2.5;
    # conservative bounds
    assert ratio.mean() > 1.8 and ratio.min() > 1.2, ratio
    v0, v1 = np.mean(m["initial"]["vel_err"]), np.mean(m["final"]["vel_err"])
    assert v1 < 0.9 * v0, (v0, v1)  # velocity error against 0.1 m/s falls
    f0, f1 = np.mean(m["initial"]["f_ext_mean"]), np.mean(m["final"]["f_ext_mean"])
    assert f1 <= f0, (f0, f1)  # the external force does not rise
    assert not any(m["final"]["diverged"])
    for name in ("learning_curve.png", "velocity.png", "ext_force.png", "updates.csv", "traces.csv"):
        assert (tmp_path / name).stat().st_size > 0
