"""`--backend auto` by measurement (`saphari_jax.engine.choice`) and the heartbeat of long runs."""

import io
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from saphari_jax.engine import choice, parallel

ROOT = Path(__file__).resolve().parents[1]
MODEL = {"device": "test GPU", "native": {"r_thread": 50e3},
         "mjx": {"t0_s": 7e-4, "r_max": 7e6}, "warp": {"t0_s": 3e-4, "r_max": 2e7}}


def test_no_gpu_is_native():
    c = choice.choose(100_000, gpu=False, warp_ok=False, threads=2, model=MODEL)
    assert c.backend == "native" and "no GPU" in c.reason


def test_small_batch_native_large_batch_warp():
    assert choice.choose(60, gpu=True, warp_ok=True, threads=16, model=MODEL).backend == "native"
    big = choice.choose(6144, gpu=True, warp_ok=True, threads=16, model=MODEL)
    assert big.backend == "warp" and "6144 rollouts" in big.reason and "test GPU" in big.reason


def test_without_warp_the_next_fastest():
    assert choice.choose(6144, gpu=True, warp_ok=False, threads=16, model=MODEL).backend == "mjx"
    assert choice.choose(6144, gpu=True, warp_ok=False, threads=512, model=MODEL).backend == "native"


def test_rates_follow_the_model():
    r = choice.predicted(64, 16, MODEL)
    assert r["native"] == pytest.approx(16 * 50e3)
    assert r["warp"] == pytest.approx(64 / (3e-4 + 64 / 2e7))


def test_packaged_model_is_the_fit_of_the_committed_measurements():
    """throughput.json is what `bench_engines --fit-only` fits to benchmarks/results/gpu/engines.json."""
    from benchmarks.bench_engines import fit

    res = json.loads((ROOT / "benchmarks" / "results" / "gpu" / "engines.json").read_text())
    want = fit(res["rows"], res["device"])
    got = choice.load()
    assert got.keys() == want.keys()
    for k in ("native", "mjx", "warp"):
        for f, v in want[k].items():
            assert got[k][f] == pytest.approx(v, rel=1e-12), (k, f)


def test_heartbeat_prints_phase_and_time(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with parallel.beating("push", period=0.05):
        parallel.phase("update 3 of 7")
        time.sleep(0.3)
    lines = [ln for ln in err.getvalue().splitlines() if ln]
    assert len(lines) >= 2, lines
    assert all(ln.startswith("push: ") and " s elapsed" in ln for ln in lines), lines
    assert "update 3 of 7" in lines[-1]
    n = len(lines)
    time.sleep(0.15)
    assert len([ln for ln in err.getvalue().splitlines() if ln]) == n  # stopped with the block


def test_heartbeat_off_is_silent(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with parallel.beating("push", enabled=False, period=0.01):
        time.sleep(0.05)
    assert err.getvalue() == ""


def test_backend_warp_without_a_cuda_device_falls_back_in_one_line(capsys):
    """`--backend warp` where MuJoCo Warp cannot run (no CUDA device here, or not installed): one line, then the
    fastest of the other engines (native on a machine without a GPU), float64 again."""
    from experiments import push

    cfg = push.PushConfig(seeds=(0,), backend="warp").resolved().validate()
    assert cfg.physics["precision"] == "float32"
    new = push.fallback_from_warp("push", cfg)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("push: backend warp: ") and "running on native instead" in err[0], err
    assert new.backend == "native" and "precision" not in new.physics


def test_backend_warp_refusals():
    from experiments import push
    from saphari_jax.config import InputError

    with pytest.raises(InputError, match=r"^physics.precision = 'float64' is out of range; allowed: 'float32' on "
                                         r"backend 'warp'"):
        push.PushConfig(backend="warp", physics={"precision": "float64"}).validate()
