"""The main job: the default pushing reproduction shows what the paper's Sec. 2.4 states (slow).

The checks are the paper's own statements in numbers (`experiments.report.claims`); the run is
the embedded default on the native backend (the MJX backend learns the same way: README,
"The pushing reproduction", from benchmarks/results/pushing/).
"""

import json

import numpy as np
import pytest

from experiments import push


@pytest.mark.slow
def test_default_reproduction_shows_the_papers_claims(tmp_path):
    cfg = push.PushConfig(backend="native")
    assert len(cfg.seeds) >= 5
    push.run(cfg, str(tmp_path), progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    failed = [c for c in m["claims"] if not c["pass"]]
    assert not failed, failed
    assert m["random_seeds_no_longer_pushing_the_box"] == []
    assert not any(m["final"]["diverged"])
    assert np.all(np.asarray(m["final"]["cost"]) < np.asarray(m["initial"]["cost"]))
    for name in ("learning_curve.png", "velocity.png", "ext_force.png", "stiffness.png", "updates.csv",
                 "traces.csv", "claims.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert (tmp_path / "claims.md").read_text().count("| yes |") == len(m["claims"])
