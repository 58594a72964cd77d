"""The sweep: config errors before any compile, kill and resume, 4 fake devices against 1."""

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from experiments import inputs, push, sweep
from saphari_jax.engine import checkpoint

# 1 s of pushing, 30 rollouts (6 tells), 2 noise levels x 3 seeds = 6 learners (padded to
# 8 on 4 devices), no attractor-only twins (`test_ablation_twins` has them). One noise model:
# one compile per process.
TINY = {"base": {"total_rollouts": 30, "physics": {"duration": 1.0}, "demo_t_start": 0.1,
                 "demo_t_move": 0.8, "ablation": False},
        "grid": {"xi_x": [0.005, 0.02]}, "seeds": [0, 1, 2]}
N_TELLS = 6
# 4 devices vs 1: each device runs a vmap over 2 learners instead of 6, and XLA's CPU code
# for another batch shape rounds differently in the last float64 bit (measured: <= 7e-14
# relative after 6 tells); 1e-9 leaves room for the contact dynamics to amplify that.
DEVICE_RTOL = 1e-9


def _parse(*argv):
    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture
def no_compile(monkeypatch):
    """Fails the test if the sweep gets as far as starting devices or building the task."""
    def boom(*a, **k):
        raise AssertionError("reached device start / build: the error came too late")
    monkeypatch.setattr(sweep, "init_devices", boom)
    monkeypatch.setattr(push, "build", boom)


def _run_main(tmp_path, capsys, cfg=None, *argv):
    args = list(argv)
    if cfg is not None:
        path = tmp_path / "cfg.json"
        path.write_text(json.dumps(cfg))  # json writes NaN as NaN, which json.load reads back
        args += ["--config", str(path)]
    rc = sweep.main(_parse("--out", str(tmp_path / "out"), "--no-progress", *args))
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("cfg,argv,match", [
    ({"grid": {"xi_x": []}}, (), r"grid\['xi_x'\] = \[\] .*non-empty list"),
    ({"settings": []}, (), r"settings = \[\] .*non-empty list"),
    ({"grid": {"xi_x": [0.01]}, "seeds": []}, (), r"seeds = \[\] "),
    ({"grid": {}}, (), r"grid = \{\} .*no setting"),
    ({"grid": {"xi_x": [0.01]}, "seeds": [0, 0]}, (), r"seeds = \[0, 0\] .*distinct"),
    ({"grid": {"xi_x": [0.01]}, "seeds": "12"}, (), r"seeds = '12' "),
    ({"grid": {"xi_x": [0.01]}, "base": {"total_rollouts": 20.0}}, (), r"base.total_rollouts = 20.0 "),
    (None, ("--xi-x", "0.01", "-0.01"), "xi_x"),
    (None, ("--xi-x", "nan"), "xi_x"),
    ({"grid": {"p_factor": [float("nan")]}}, (), "p_factor"),
    ({"grid": {"decay": [0.0]}}, (), "decay"),
    ({"xi_x": [0.01]}, (), r"unknown key\(s\) \['xi_x'\]"),
    ({"grid": {"xi": [0.01]}}, (), r"unknown grid key\(s\) \['xi'\]"),
    ({"settings": [{"xi_x": 0.01, "sigma": 2}]}, (), r"unknown key\(s\) \['sigma'\]"),
    ({"base": {"total_rolouts": 20}}, (), r"unknown key.*total_rolouts"),
    ({"base": {"physics": {"box_mas": 1.0}}, "grid": {"xi_x": [0.01]}}, (), "unknown physics key"),
    ({"grid": {"noise_model": ["gauss"]}}, (), "noise_model"),
    (None, ("--xi-x", "0.01", "0.02", "--decay", "0.9", "--zip"), "same number of values"),
    ({"grid": {"xi_x": [0.01, 0.01]}}, (), "repeat a setting"),
])
def test_bad_input_fails_before_any_compile(tmp_path, capsys, no_compile, cfg, argv, match):
    import re

    rc, err = _run_main(tmp_path, capsys, cfg, *argv)
    assert rc == 2
    assert re.search(match, err), err
    assert not (tmp_path / "out").exists()


def test_foreign_results_folder_is_left_alone(tmp_path, capsys, no_compile):
    out = tmp_path / "out"
    other = sweep.SweepConfig.from_dict(dict(TINY, seeds=[7])).validate().hash_dict()
    checkpoint.save(str(out / inputs.CKPT), {"a": np.zeros(2)},
                    meta={"config_hash": inputs.config_hash(other), "n_done": 1, "rows": []})
    (out / "results.csv").write_text("another sweep's table\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    for extra in ((), ("--resume",)):
        rc, err = _run_main(tmp_path, capsys, TINY, *extra)
        assert rc == 2 and "another run" in err, err
    # the run hashes the backend it resolves "auto" to
    resolved = dict(TINY, base=dict(TINY["base"], backend=push.resolve_backend("auto")))
    mine = sweep.SweepConfig.from_dict(resolved).validate().hash_dict()
    checkpoint.save(str(out / inputs.CKPT), {"a": np.zeros(2)},
                    meta={"config_hash": inputs.config_hash(mine), "n_done": 1, "rows": []})
    rc, err = _run_main(tmp_path, capsys, TINY)  # our own checkpoint, but no --resume
    assert rc == 2 and "--resume" in err, err
    (out / inputs.CKPT).write_bytes(before[inputs.CKPT])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_grid_list_and_groups():
    plain = sweep.config_from_args(_parse("--xi-x", "0.005", "0.01", "--seeds", "0"))
    assert plain.ablation_settings() == [] and not any(lab["ablation"] for lab in plain.learners())  # off by default
    cfg = sweep.config_from_args(_parse("--xi-x", "0.005", "0.01", "--noise-model", "psd", "sym_proj",
                                        "--seeds", "0", "1", "2", "--ablation", "true"))
    labs = [lab for lab in cfg.learners() if not lab["ablation"]]
    assert len(labs) == 12 and [lab["learner"] for lab in labs] == list(range(12))
    assert {(lab["xi_x"], lab["noise_model"]) for lab in labs} == {
        (x, m) for x in (0.005, 0.01) for m in ("psd", "sym_proj")}
    assert all(lab["p_factor"] == 0.02 and lab["decay"] == 0.99 for lab in labs)  # push defaults
    # one attractor-only twin (p_factor 0) per xi_x, shared by both noise models, after the swept settings
    twins = [lab for lab in cfg.learners() if lab["ablation"]]
    assert [(lab["xi_x"], lab["p_factor"], lab["seed"]) for lab in twins] == [
        (x, 0.0, s) for x in (0.005, 0.01) for s in (0, 1, 2)]
    assert [cfg.twin_of(j) for j in range(len(cfg.all_settings()))] == [4, 4, 5, 5, None, None]
    held = sweep.config_from_args(_parse("--p-factor", "0", "0.02", "--seeds", "0", "--ablation", "true"))
    assert held.ablation_settings() == [] and held.twin_of(1) == 0  # the sweep's own p_factor 0 is the twin
    off = sweep.config_from_args(_parse("--xi-x", "0.01", "0.02", "--ablation", "false"))
    assert off.ablation_settings() == [] and off.twin_of(0) is None
    zipped = sweep.config_from_args(_parse("--xi-x", "0.005", "0.01", "--decay", "0.9", "0.95", "--zip",
                                           "--seeds", "4"))
    assert [(s["xi_x"], s["decay"]) for s in zipped.setting_list()] == [(0.005, 0.9), (0.01, 0.95)]
    # the hash ignores how a setting was written down, not what it is
    a = sweep.SweepConfig.from_dict({"grid": {"xi_x": [0.01]}}).validate().hash_dict()
    b = sweep.SweepConfig.from_dict({"settings": [{"xi_x": 0.01}]}).validate().hash_dict()
    assert inputs.config_hash(a) == inputs.config_hash(b)


# --- subprocess runs of the real pushing task -------------------------------------------

def _env(cache, devices=None):
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    env.pop("XLA_FLAGS", None)
    if devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _cmd(out, cfg_path, *extra):
    return [sys.executable, "-m", "saphari_jax.cli", "sweep", "--config", str(cfg_path), "--out",
            str(out), "--no-progress", *extra]


def _rows(folder):
    with open(os.path.join(folder, "results.csv")) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 1-device run of TINY (and the shared compilation cache)."""
    root = tmp_path_factory.mktemp("sweep")
    cfg_path = root / "tiny.json"
    cfg_path.write_text(json.dumps(TINY))
    cache = root / "jax_cache"
    full = root / "full"
    subprocess.run(_cmd(full, cfg_path), check=True, env=_env(cache), capture_output=True, timeout=900)
    return root, cfg_path, cache, full


@pytest.mark.slow
def test_kill_and_resume_loses_nothing(reference):
    """SIGKILL a sweep after its second checkpoint; --resume gives the uninterrupted table."""
    root, cfg_path, cache, full = reference
    cut = root / "cut"
    proc = subprocess.Popen(_cmd(cut, cfg_path), env=_env(cache), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = cut / inputs.CKPT
    deadline, n_done, saved = time.time() + 600, 0, []
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists():
            with np.load(ckpt) as z:
                meta = json.loads(bytes(z["__meta__"]).decode())
            n_done, saved = meta["n_done"], meta["rows"]
            if n_done >= 2:
                break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 2 <= n_done < N_TELLS, n_done  # killed part-way
    with np.load(ckpt) as z:  # what the killed run had finished is all on disk
        meta = json.loads(bytes(z["__meta__"]).decode())
    assert meta["n_done"] >= n_done and len(meta["rows"]) == 6 * meta["n_done"]
    assert not (cut / "results.csv").exists()
    bad = subprocess.run(_cmd(cut, cfg_path), env=_env(cache), capture_output=True, timeout=900)
    assert bad.returncode == 2 and b"--resume" in bad.stderr  # refuses to overwrite
    subprocess.run(_cmd(cut, cfg_path, "--resume"), check=True, env=_env(cache), capture_output=True,
                   timeout=900)
    assert (cut / "results.csv").read_bytes() == (full / "results.csv").read_bytes()
    rows = _rows(full)
    assert len(rows) == 6 * (N_TELLS + 1)  # every learner, every tell and its final policy
    by_key = {(int(r["learner"]), int(r["tell"])): r for r in rows}
    for r in saved:  # no finished update lost: the killed run's rows are in the final table
        assert math.isclose(float(by_key[(r["learner"], r["tell"])]["cost"]), r["cost"], rel_tol=0)
    s_full = json.loads((full / "summary.json").read_text())
    s_cut = json.loads((cut / "summary.json").read_text())
    assert s_full["best"] == s_cut["best"]
    for name in ("learning_curves.png", "final_cost.png", "config.json"):
        assert (cut / name).exists()


@pytest.mark.slow
def test_four_devices_match_one(reference):
    root, cfg_path, cache, full = reference
    out4 = root / "four"
    subprocess.run(_cmd(out4, cfg_path), check=True, env=_env(cache, devices=4), capture_output=True,
                   timeout=900)
    assert json.loads((out4 / "summary.json").read_text())["devices"]["n_devices"] == 4
    a, b = _rows(full), _rows(out4)
    assert len(a) == len(b) == 6 * (N_TELLS + 1)  # the 2 padding copies are dropped
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            try:
                va, vb = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], k
                continue
            if math.isnan(va):
                assert math.isnan(vb), k
            else:
                assert math.isclose(va, vb, rel_tol=DEVICE_RTOL, abs_tol=1e-12), (k, va, vb)


def test_ablation_twins(tmp_path):
    """The attractor-only twins learn beside the swept settings; the gap is in results.csv and the summary."""
    from experiments import sweep

    cfg = sweep.SweepConfig.from_dict({"base": dict(TINY["base"], ablation=True, backend="native",
                                                    total_rollouts=15),
                                       "grid": {"p_factor": [0.02, 0.1]}, "seeds": [0, 1]})
    sweep.run(cfg, str(tmp_path), progress=False, plots=False)
    rows = _rows(tmp_path)
    final = {(int(r["setting"]), int(r["seed"])): r for r in rows if r["phase"] == "final"}
    assert sorted({k[0] for k in final}) == [0, 1, 2]  # two swept settings and their one twin
    for (j, seed), r in final.items():
        if j == 2:
            assert r["ablation"] == "True" and float(r["p_factor"]) == 0 and r["ablation_cost_ratio"] == ""
        else:
            ratio = float(final[(j, seed)]["cost"]) / float(final[(2, seed)]["cost"])
            assert math.isclose(float(r["ablation_cost_ratio"]), ratio, rel_tol=1e-12)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["settings"]) == 2 and len(summary["ablation_settings"]) == 1
    for t in summary["settings"]:
        twin = summary["ablation_settings"][0]
        assert math.isclose(t["ablation_cost_ratio"], t["cost_mean"] / twin["cost_mean"], rel_tol=1e-12)


def test_native_backend_sweep(tmp_path):
    """base.backend 'native': the same table from MuJoCo C on CPU threads; no sharding."""
    from experiments import sweep

    with pytest.raises(ValueError, match="backend"):
        sweep.SweepConfig.from_dict({"base": {"backend": "cuda"}, "grid": {"xi_x": [0.01]}}).validate()
    cfg = sweep.SweepConfig.from_dict(dict(TINY, base=dict(TINY["base"], backend="native")))
    with pytest.raises(ValueError, match="cannot be sharded"):
        sweep.run(cfg, str(tmp_path / "sharded"), progress=False, plots=False, cpu_devices=2)
    assert not (tmp_path / "sharded").exists()  # refused before anything was written
    sweep.run(cfg, str(tmp_path / "native"), progress=False, plots=False)
    rows = _rows(tmp_path / "native")
    assert len(rows) == 6 * (N_TELLS + 1)  # 2 noise levels x 3 seeds, every tell and the final policy
    assert all(math.isfinite(float(r["cost"])) for r in rows)
    best = json.loads((tmp_path / "native" / "summary.json").read_text())["best"]
    assert best["swept"]["xi_x"] in (0.005, 0.02) and math.isfinite(best["cost_mean"])


def test_print_config_round_trip(tmp_path, capsys):
    """`sweep --print-config ... > s.json` then `sweep --config s.json --print-config` prints the same sweep."""
    from saphari_jax import cli

    argv = ["sweep", "--xi-x", "0.01", "0.02", "--seeds", "0", "1", "--rollouts", "15", "--print-config"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr()
    assert "2 setting(s)" in printed.err
    path = tmp_path / "s.json"
    path.write_text(printed.out)
    assert cli.main(["sweep", "--config", str(path), "--print-config"]) == 0
    again = capsys.readouterr()
    assert again.err.count("\n") == 1 and json.loads(again.out) == json.loads(printed.out)
    assert json.loads(printed.out)["grid"] == {"xi_x": [0.01, 0.02]}


def test_summary_and_figure_give_one_interval():
    """The summary's 95 % CI of a setting's final cost is the band final_cost.png draws for it."""
    from matplotlib.figure import Figure

    from experiments import sweep_report

    finals = np.array([3.1e7, 2.9e7, 3.6e7, 3.0e7, 3.3e7])
    ci = sweep_report._ci95(finals)
    ax = Figure().subplots()
    sweep_report._band(ax, [0.01], finals[:, None], "C0", "", len(finals), points=True)
    (band,) = [c for c in ax.collections if c.get_label().endswith("(bootstrap)")]
    ys = band.get_paths()[0].vertices[:, 1]
    assert ci[0] < np.mean(finals) < ci[1]
    np.testing.assert_allclose([ys.min(), ys.max()], ci, rtol=1e-12)
    assert sweep_report._ci95(finals[:1]) is None and sweep_report._ci95(np.r_[finals, np.inf]) is None
