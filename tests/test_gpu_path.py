"""The GPU code path, run on the CPU: the GPU preset forced on, its physics check and its fallback (slow).

On a GPU the pusher runs MJX in float32 with 4 line-search iterations (`push.GPU_PRESET`) while the box
after the initial policies stays within `push.BOX_TOL` of MuJoCo C float64; else the run falls
back to float64 with the default solver. Here `pushing_task.on_gpu` is forced true, so the same code
runs on a tiny sweep without a GPU and cannot rot between GPU runs.
"""

import json

import pytest

from experiments import push, pushing_task, sweep

TINY = {"base": {"backend": "mjx", "total_rollouts": 15, "physics": {"duration": 1.0}, "demo_t_start": 0.1,
                 "demo_t_move": 0.8, "ablation": False},
        "grid": {"xi_x": [0.01, 0.02]}, "seeds": [0, 1]}


@pytest.fixture
def gpu(monkeypatch):
    monkeypatch.setattr(pushing_task, "on_gpu", lambda: True)


@pytest.mark.slow
def test_preset_on_a_tiny_sweep(gpu, tmp_path, capsys, monkeypatch):
    """The preset applies (float32, 4 + 4 iterations), its check passes within `push.BOX_TOL`, the sweep learns."""
    cfg = sweep.SweepConfig.from_dict(TINY).validate()
    assert cfg.push_config().resolved().uses_preset()
    assert sweep.run(cfg, str(tmp_path), progress=False, plots=False) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    check = summary["physics_check"]
    assert check["pass"] and 0 < check["box_diff_max_m"] <= push.BOX_TOL
    assert check["physics"] == {**TINY["base"]["physics"], **push.GPU_PRESET}
    effective = json.loads((tmp_path / "config.json").read_text())["effective_base"]
    assert effective["physics"] == {**TINY["base"]["physics"], **push.GPU_PRESET} and summary["n_learners"] == 4
    assert all(s["cost_mean"] > 0 for s in summary["settings"])
    assert "running float64" not in capsys.readouterr().err


@pytest.mark.slow
def test_preset_falls_back_when_its_check_fails(gpu, tmp_path, capsys, monkeypatch):
    """A check the preset cannot pass (tolerance 0): one line, then the sweep runs float64 with the default solver."""
    monkeypatch.setattr(pushing_task, "BOX_TOL", 0.0)
    cfg = sweep.SweepConfig.from_dict(TINY).validate()
    assert sweep.run(cfg, str(tmp_path), progress=False, plots=False) == 0
    err = capsys.readouterr().err
    assert err.count("running float64 with the default solver instead") == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert not summary["physics_check"]["pass"] and summary["physics_check"]["box_diff_max_m"] > 0
    effective = json.loads((tmp_path / "config.json").read_text())["effective_base"]
    assert effective["gpu_preset"] is False and "precision" not in effective["physics"]
    assert summary["software"]["jax"] and summary["n_learners"] == 4
