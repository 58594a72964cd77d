"""The pushing experiment: config errors, the results-folder guard, kill and resume."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from typing import NamedTuple

import numpy as np
import pytest

from experiments import inputs, push
from saphari_jax.cdmp import CDMPParams
from saphari_jax.engine import checkpoint

# a small but complete run: 1 seed, 2 s of pushing, 20 rollouts (4 tells)
TINY = {"seeds": [3], "total_rollouts": 20, "physics": {"duration": 2.0}, "demo_t_move": 1.5}


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown key.*'xi'"):
        push.PushConfig.from_dict({"xi": 0.1})
    with pytest.raises(ValueError, match="xi_x"):
        push.PushConfig.from_dict({"xi_x": -0.1}).validate()
    with pytest.raises(ValueError, match="decay"):
        push.PushConfig.from_dict({"decay": float("nan")}).validate()
    with pytest.raises(ValueError, match="total_rollouts"):
        push.PushConfig.from_dict({"total_rollouts": 17}).validate()
    with pytest.raises(ValueError, match="n_reuse"):
        push.PushConfig.from_dict({"n_reuse": 6}).validate()
    with pytest.raises(ValueError, match="unknown physics key"):
        push.PushConfig.from_dict({"physics": {"box_mas": 1.0}}).validate()
    with pytest.raises(ValueError, match="box_mass"):
        push.PushConfig.from_dict({"physics": {"box_mass": -1.0}}).validate()
    with pytest.raises(ValueError, match="seeds"):
        push.PushConfig.from_dict({"seeds": []}).validate()


def test_cli_config_errors_are_one_line(capsys):
    from saphari_jax import cli

    assert cli.main(["push", "--robot", "arm", "--box-joint", "upright", "--print-config"]) == 2
    err = capsys.readouterr().err
    assert "push: error:" in err and "box_joint" in err
    assert cli.main(["push", "--box-joint", "upright", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["physics"] == {"box_joint": "upright"}


class _Learned(NamedTuple):
    theta: CDMPParams  # a learner state's parameters, keyed .theta.* as in a run's checkpoint


LEARNED = _Learned(CDMPParams(np.zeros((1, 10, 3)), np.tile(400.0 * np.eye(3), (1, 10, 1, 1)), np.full(1, 40.0)))


def test_results_folder_guard(tmp_path):
    cfg = push.PushConfig.from_dict(TINY).validate().to_dict()
    other = dict(cfg, xi_x=0.5)
    checkpoint.save(str(tmp_path / inputs.CKPT), LEARNED,
                    meta={"config_hash": inputs.config_hash(other), "n_done": 1, "rows": []})
    before = (tmp_path / inputs.CKPT).read_bytes()
    with pytest.raises(ValueError, match="another run"):
        inputs.prepare_folder(str(tmp_path), cfg, resume=True)
    checkpoint.save(str(tmp_path / inputs.CKPT), LEARNED,
                    meta={"config_hash": inputs.config_hash(cfg), "n_done": 1, "rows": []})
    with pytest.raises(ValueError, match="--resume"):
        inputs.prepare_folder(str(tmp_path), cfg, resume=False)
    assert inputs.prepare_folder(str(tmp_path), cfg, resume=True).endswith(inputs.CKPT)
    assert before != (tmp_path / inputs.CKPT).read_bytes()  # only our own writes changed it


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    tree = {"x": np.arange(3.0), "y": (np.ones((2, 2), np.float32), np.int32(4))}
    path = str(tmp_path / "c.npz")
    checkpoint.save(path, tree, meta={"k": 1})
    out, meta = checkpoint.load(path, tree)
    assert meta == {"k": 1, "digest": checkpoint.digest(checkpoint._flat(tree), {"k": 1})}
    np.testing.assert_array_equal(out["y"][0], tree["y"][0])
    with pytest.raises(ValueError, match="shape"):
        checkpoint.load(path, {"x": np.arange(4.0), "y": tree["y"]})


def _read_rows(folder):
    with open(os.path.join(folder, "updates.csv")) as f:
        return list(csv.DictReader(f))


def _cmd(out, cfg_path, *extra):
    return [sys.executable, "-m", "saphari_jax.cli", "push", "--config", str(cfg_path), "--out",
            str(out), "--no-progress", *extra]


@pytest.mark.slow
def test_kill_and_resume_loses_nothing(tmp_path):
    """SIGKILL a run after its second checkpoint; --resume gives the uninterrupted table.

    On the native backend (each process compiles in ~5 s instead of ~25 s on MJX); the
    checkpoint and resume logic is the runner's, shared by both backends, and the sweep's
    kill-and-resume test covers it on MJX.
    """
    cfg_path = tmp_path / "tiny.json"
    cfg_path.write_text(json.dumps(dict(TINY, backend="native", total_rollouts=100)))
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    full = tmp_path / "full"
    subprocess.run(_cmd(full, cfg_path), check=True, env=env, capture_output=True, timeout=900)
    cut = tmp_path / "cut"
    proc = subprocess.Popen(_cmd(cut, cfg_path), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = cut / inputs.CKPT
    deadline = time.time() + 600
    n_done = 0
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists():
            with np.load(ckpt) as z:
                n_done = json.loads(bytes(z["__meta__"]).decode())["n_done"]
            if n_done >= 2:
                break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 2 <= n_done < 20, n_done  # killed part-way
    with pytest.raises(subprocess.CalledProcessError):  # refuses to overwrite without --resume
        subprocess.run(_cmd(cut, cfg_path), check=True, env=env, capture_output=True, timeout=900)
    subprocess.run(_cmd(cut, cfg_path, "--resume"), check=True, env=env, capture_output=True,
                   timeout=900)
    assert _read_rows(cut) == _read_rows(full)
    for name in ("learning_curve.png", "velocity.png", "ext_force.png", "metrics.json", "traces.csv"):
        assert (cut / name).exists()


def test_arm_robot_config():
    """`robot: arm` takes ArmConfig physics keys and refuses an unreachable goal before any rollout."""
    cfg = push.PushConfig.from_dict({"robot": "arm", "physics": {"with_box": False}}).validate()
    assert cfg.physics_config().with_box is False
    with pytest.raises(ValueError, match="robot"):
        push.PushConfig.from_dict({"robot": "kuka"}).validate()
    with pytest.raises(ValueError, match="unknown physics key"):
        push.PushConfig.from_dict({"robot": "arm", "physics": {"n_substep": 2}}).validate()
    far = push.PushConfig.from_dict({"robot": "arm", "physics": {"x_goal": [0.5, 2.0, 0.05]}}).validate()
    with pytest.raises(ValueError, match="x_goal"):
        push.build(far)


@pytest.mark.slow
def test_native_backend_runs_the_push_loop(tmp_path):
    """`backend: native` drives the same learners through MuJoCo C; same outputs, finite costs."""
    cfg = push.PushConfig.from_dict(dict(TINY, backend="native")).validate()
    push.run(cfg, str(tmp_path), progress=False)
    rows = _read_rows(tmp_path)
    # the configured learner and its attractor-only twin (same seed, p_factor 0), every update
    assert len(rows) == 2 * cfg.n_tells and all(np.isfinite(float(r["cost"])) for r in rows)
    assert sorted({(r["learner"], float(r["p_factor"])) for r in rows}) == [("attractors_only", 0.0),
                                                                            ("c_pi2", cfg.p_factor)]
    m = json.loads((tmp_path / "metrics.json").read_text())
    twin = m["final_attractors_only"]
    last = {r["learner"]: float(r["cost"]) for r in rows if int(r["tell"]) == cfg.n_tells}
    assert len(twin["cost"]) == len(cfg.seeds) and twin["cost"][0] != m["final"]["cost"][0]
    assert last["attractors_only"] != last["c_pi2"]
    names = [c["claim"] for c in m["claims"]]
    assert any(n.startswith("C-PI2 needs its stiffness learning") for n in names)
    assert any("rises by >= 40 N/m over the window" in n for n in names)
    # the arm runs natively on its "actuators" controller; "projected" needs MJX
    assert push.PushConfig.from_dict({"backend": "native", "robot": "arm"}).validate().physics_config().controller \
        == "actuators"
    with pytest.raises(ValueError, match="controller"):
        push.PushConfig.from_dict({"backend": "native", "robot": "arm",
                                   "physics": {"controller": "projected"}}).validate()
    with pytest.raises(ValueError, match="backend"):
        push.PushConfig.from_dict({"backend": "cuda"}).validate()


def test_gpu_preset_applies_only_to_the_pusher_on_mjx_on_a_gpu(monkeypatch):
    import jax

    cfg = push.PushConfig(backend="mjx")
    assert cfg.resolved().physics == {}  # this machine: a CPU
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    on = cfg.resolved()
    assert on.physics == push.GPU_PRESET and on.uses_preset()
    assert on.without_preset().physics == {} and not on.without_preset().gpu_preset
    assert push.PushConfig(backend="mjx", gpu_preset=False).resolved().physics == {}
    assert push.PushConfig(backend="mjx", robot="arm").resolved().physics == {}
    assert push.PushConfig(backend="native").resolved().physics == {}
    mine = push.PushConfig(backend="mjx", physics={"precision": "float64"}).resolved()
    assert mine.physics == {"precision": "float64"}  # a physics field the user set keeps the preset out


@pytest.mark.slow
def test_physics_check_against_mujoco_c():
    """MJX float64 with the default solver tracks MuJoCo C: the check passes; the box moved."""
    cfg = push.PushConfig(seeds=(0,), backend="mjx", total_rollouts=10, demo_t_start=0.0, demo_t_move=1.0,
                          physics={"duration": 1.5})
    check = push.physics_check(cfg)
    assert check["pass"] and check["box_diff_max_m"] < 1e-3, check


def test_a_run_whose_every_rollout_diverges_stops(tmp_path):
    """Every rollout non-finite (a bound no state can keep): the run stops with an error, no outputs."""
    from saphari_jax.engine.parallel import NonFinite

    cfg = push.PushConfig.from_dict(dict(TINY, backend="native", physics=dict(TINY["physics"], bound=1e-6)))
    with pytest.raises(NonFinite, match="every rollout of update 1"):
        push.run(cfg.validate(), str(tmp_path), progress=False, video=False)
    assert not (tmp_path / "metrics.json").exists()
