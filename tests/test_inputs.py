"""Bad inputs through the real command line: refused before any compile, in one line, exit 2.

Every case runs the `saphari-jax` command line and checks: exit code 2, exactly one
non-empty line on stderr that names the problem, no traceback, and nothing in the case's
folder (the config file, a pre-existing --out) created, changed or removed. The cases in
`FRESH` (one per command and per kind of refusal) each run `python -m saphari_jax.cli` in
a process of their own, so what a fresh start prints is checked too; the others run one
after another in one process (`tests/cli_driver.py`), which saves a Python start and a JAX
import per case.
The checkpoint cases start from a copy of one finished tiny run on the native backend
(the module fixture, about 10 s); every other case stops before anything is built.
"""

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import pytest

CLI = [sys.executable, "-m", "saphari_jax.cli"]
ROOT = Path(__file__).resolve().parents[1]
# 1 random seed, 0.3 s of pushing, 10 rollouts (2 updates) on MuJoCo C: compiles in seconds
TINY = {"seeds": [0], "total_rollouts": 10, "physics": {"duration": 0.3}, "backend": "native"}
SWEEP = {"base": {k: v for k, v in TINY.items() if k != "seeds"}, "grid": {"xi_x": [0.01]}, "seeds": [0]}


def _env(cache: Path) -> dict:
    return dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                PYTHONPATH=str(ROOT))


def _cli(argv, cache: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in argv], capture_output=True, text=True, timeout=600,
                          env=_env(cache), cwd=ROOT, **kw)


def _snapshot(folder: Path) -> dict:
    """Every file and folder under `folder`: bytes and modification time of each file."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns) if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """(folder of a finished tiny push run, its config file, the compilation cache)."""
    root = tmp_path_factory.mktemp("inputs")
    cfg = root / "tiny.json"
    cfg.write_text(json.dumps(TINY))
    done, cache = root / "done", root / "jax_cache"
    r = _cli(["push", "--config", cfg, "--out", done, "--no-progress"], cache)
    assert r.returncode == 0, r.stderr
    return done, cfg, cache


# --- ways to prepare --out -------------------------------------------------------------

def _copy_finished(out: Path, done: Path) -> None:
    shutil.copytree(done, out)


def _rewrite_checkpoint(out: Path, done: Path, edit: Callable[[dict, dict], None]) -> None:
    """A copy of the finished run whose checkpoint entries / meta `edit` changed (rewritten as npz)."""
    _copy_finished(out, done)
    path = out / "checkpoint.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    edit(arrays, meta)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _nan_theta(arrays, meta):
    arrays[".theta.theta_x"] = arrays[".theta.theta_x"].copy()
    arrays[".theta.theta_x"][0, 3, 1] = np.nan


def _cut_rows(arrays, meta):
    meta["rows"] = meta["rows"][:-1]


def _flip_byte(out: Path, done: Path) -> None:
    """One byte flipped inside the stored data of the checkpoint's theta_x (as a failing disk would)."""
    _copy_finished(out, done)
    path = out / "checkpoint.npz"
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(".theta.theta_x.npy")
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26:info.header_offset + 30])
    data = info.header_offset + 30 + name_len + extra_len
    raw[data + info.compress_size // 2] ^= 0x10
    path.write_bytes(bytes(raw))


def _truncate(out: Path, done: Path) -> None:
    _copy_finished(out, done)
    path = out / "checkpoint.npz"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _outputs_only(*names):
    def setup(out: Path, done: Path) -> None:
        out.mkdir()
        for n in names:
            (out / n).write_text("an earlier run's output\n")
    return setup


def _a_file(out: Path, done: Path) -> None:
    out.write_text("not a folder\n")


def _foreign_checkpoint(out: Path, done: Path) -> None:
    out.mkdir()
    (out / "checkpoint.npz").write_text("not a checkpoint\n")


class Case(NamedTuple):
    id: str
    argv: list  # after `saphari-jax`; "{out}", "{cfg}", "{tiny}", "{sweep}" are filled in
    match: str  # regex the stderr line must match
    config: object = None  # written to {cfg}: JSON (str: the file's text as is)
    setup: Callable | None = None  # prepares {out}


PUSH = ["push", "--out", "{out}", "--no-progress"]
PUSH_CFG = PUSH + ["--config", "{cfg}"]
PUSH_TINY = PUSH + ["--config", "{tiny}"]
SWEEP_CFG = ["sweep", "--out", "{out}", "--no-progress", "--config", "{cfg}"]

CASES = [
    # push: command-line flags
    Case("rollouts-zero", PUSH + ["--rollouts", "0"], r"^saphari-jax push: error: total_rollouts = 0 is out of range"),
    Case("rollouts-cap", PUSH + ["--rollouts", "100010"], r"total_rollouts = 100010 .*100000"),
    Case("rollouts-float-flag", PUSH + ["--rollouts", "20.5"], r"--rollouts: invalid int value: '20.5'"),
    Case("seeds-duplicate", PUSH + ["--seeds", "0", "0"], r"seeds = \[0, 0\] .*distinct"),
    Case("seeds-negative", PUSH + ["--seeds", "-1"], r"seeds = \[-1\]"),
    Case("w-obj-nan", PUSH + ["--w-obj", "nan"], r"w_obj = nan .*finite"),
    Case("unknown-flag", PUSH + ["--xi", "0.1"], r"unrecognized arguments: --xi"),
    Case("resume-and-overwrite", PUSH + ["--resume", "--overwrite"],
         r"--overwrite: not allowed with argument --resume"),
    Case("xi-x-flag-negative", PUSH + ["--xi-x", "-0.5"], r"xi_x = -0.5 is out of range; allowed: a number in \[0, 1\] m"),
    Case("per-step-noise-flag", PUSH + ["--per-step-noise", "maybe"], r"--per-step-noise: 'maybe' is not true or false"),
    Case("gpu-preset-flag", PUSH + ["--gpu-preset", "2"], r"--gpu-preset: '2' is not true or false"),
    Case("duration-zero", PUSH + ["--duration", "0"], r"physics.duration = 0.0 "),
    Case("abbreviated-flag", PUSH + ["--xi-", "0.1"], r"unrecognized arguments: --xi-"),
    Case("arm-box-joint", PUSH + ["--robot", "arm", "--box-joint", "upright"], r"unknown physics key.*'box_joint'"),
    # push: the JSON config
    Case("seeds-string", PUSH_CFG, r"seeds = '12' ", {"seeds": "12"}),
    Case("seeds-float", PUSH_CFG, r"seeds = \[0.5\] ", {"seeds": [0.5]}),
    Case("seeds-empty", PUSH_CFG, r"seeds = \[\] ", {"seeds": []}),
    Case("total-rollouts-float", PUSH_CFG, r"total_rollouts = 20.0 is out of range; allowed: an int",
         {"total_rollouts": 20.0}),
    Case("top-level-list", PUSH_CFG, r"--config .* holds a list at the top level", [1, 2]),
    Case("top-level-number", PUSH_CFG, r"--config .* holds a number at the top level", 3),
    Case("invalid-json", PUSH_CFG, r"--config .* is not valid JSON", '{"seeds": [0,}'),
    Case("missing-config", PUSH + ["--config", "{out}/nowhere.json"], r"--config .*nowhere.json.*cannot read"),
    Case("config-is-a-folder", PUSH + ["--config", "{out}"], r"--config .*cannot read", setup=_outputs_only()),
    Case("unknown-key", PUSH_CFG, r"unknown key\(s\) \['xi'\]", {"xi": 0.1}),
    Case("xi-x-nan", PUSH_CFG, r"xi_x = nan ", {"xi_x": float("nan")}),
    Case("w-goal-inf", PUSH_CFG, r"w_goal = inf ", {"w_goal": float("inf")}),
    Case("xi-x-negative", PUSH_CFG, r"xi_x = -0.01 is out of range; allowed: a number in \[0, 1\]", {"xi_x": -0.01}),
    Case("xi-x-bool", PUSH_CFG, r"xi_x = True ", {"xi_x": True}),
    Case("n-rollouts-float", PUSH_CFG, r"n_rollouts = 10.0 ", {"n_rollouts": 10.0}),
    Case("n-reuse-over-half", PUSH_CFG, r"n_reuse = 6 .*one of \[0, 5\]", {"n_reuse": 6}),
    Case("noise-model", PUSH_CFG, r"noise_model = 'gauss' .*'psd'", {"noise_model": "gauss"}),
    Case("per-step-noise-int", PUSH_CFG, r"per_step_noise = 1 .*true or false", {"per_step_noise": 1}),
    Case("backend", PUSH_CFG, r"backend = 'cuda' .*'native'", {"backend": "cuda"}),
    Case("robot-list", PUSH_CFG, r"robot = \['arm'\] ", {"robot": ["arm"]}),
    Case("physics-unknown-key", PUSH_CFG, r"unknown physics key\(s\) \['box_mas'\]", {"physics": {"box_mas": 1.0}}),
    Case("physics-box-mass-zero", PUSH_CFG, r"physics.box_mass = 0 .*\(0, 50\]", {"physics": {"box_mass": 0}}),
    Case("physics-not-an-object", PUSH_CFG, r"physics = \[1\] ", {"physics": [1]}),
    Case("physics-precision-int", PUSH_CFG, r"physics.precision = 64 .*a string", {"physics": {"precision": 64}}),
    Case("physics-scene-list", PUSH_CFG, r"physics.scene = \['edge'\] ", {"physics": {"scene": ["edge"]}}),
    Case("native-projected-arm", PUSH_CFG, r"physics.controller = 'projected' ",
         {"robot": "arm", "backend": "native", "physics": {"controller": "projected"}}),
    # push: the results folder
    Case("out-is-a-file", PUSH, r"--out .* exists and is not a folder", setup=_a_file),
    Case("outputs-without-checkpoint", PUSH_TINY, r"holds the outputs of an earlier run \(metrics.json\)",
         setup=_outputs_only("metrics.json")),
    Case("outputs-without-checkpoint-resume", PUSH_TINY + ["--resume"], r"no checkpoint to resume",
         setup=_outputs_only("updates.csv", "velocity.png")),
    Case("finished-without-resume", PUSH_TINY, r"already holds this run's checkpoint .*--resume", setup=_copy_finished),
    Case("another-runs-checkpoint", PUSH_TINY + ["--resume", "--rollouts", "20"], r"checkpoint of another run",
         setup=_copy_finished),
    Case("flipped-byte", PUSH_TINY + ["--resume"], r"checkpoint .* is damaged", setup=_flip_byte),
    Case("truncated-checkpoint", PUSH_TINY + ["--resume"], r"checkpoint .* is damaged", setup=_truncate),
    Case("foreign-checkpoint", PUSH_TINY + ["--resume"], r"is damaged or not a checkpoint", setup=_foreign_checkpoint),
    Case("nan-theta", PUSH_TINY + ["--resume"], r"\.theta\.theta_x holds 1 non-finite value",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _nan_theta)),
    Case("cut-rows", PUSH_TINY + ["--resume"], r"1 rows for 2 updates of 1 learner",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _cut_rows)),
    # sweep
    Case("sweep-empty-grid", SWEEP_CFG, r"^saphari-jax sweep: error: sweep config: grid = \{\} .*no setting",
         {"grid": {}, "seeds": [0]}),
    Case("sweep-no-axis", ["sweep", "--out", "{out}", "--seeds", "0"], r"grid = \{\} "),
    Case("sweep-duplicate-seeds", SWEEP_CFG, r"seeds = \[0, 0\] .*distinct", dict(SWEEP, seeds=[0, 0])),
    Case("sweep-seeds-string", SWEEP_CFG, r"seeds = '12' ", dict(SWEEP, seeds="12")),
    Case("sweep-grid-not-a-list", SWEEP_CFG, r"grid\['xi_x'\] = 0.01 .*a non-empty list",
         dict(SWEEP, grid={"xi_x": 0.01})),
    Case("sweep-unknown-grid-key", SWEEP_CFG, r"unknown grid key\(s\) \['xi'\]", dict(SWEEP, grid={"xi": [0.01]})),
    Case("sweep-grid-and-settings", SWEEP_CFG, r"not both", dict(SWEEP, settings=[{"xi_x": 0.02}])),
    Case("sweep-top-level-list", SWEEP_CFG, r"holds a list at the top level", [SWEEP]),
    Case("sweep-base-not-an-object", SWEEP_CFG, r"base = \[1\] ", dict(SWEEP, base=[1])),
    Case("sweep-base-float-rollouts", SWEEP_CFG, r"sweep config: base.total_rollouts = 20.0 ",
         dict(SWEEP, base={"total_rollouts": 20.0})),
    Case("sweep-negative-xi", ["sweep", "--out", "{out}", "--xi-x", "0.01", "-0.01"],
         r"setting \{'xi_x': -0.01\}: xi_x = -0.01 "),
    Case("sweep-cpu-devices", SWEEP_CFG + ["--cpu-devices", "0"], r"--cpu-devices = 0 ", SWEEP),
    Case("sweep-outputs-without-checkpoint", SWEEP_CFG, r"outputs of an earlier run \(results.csv, summary.json\)",
         SWEEP, _outputs_only("results.csv", "summary.json")),
    Case("sweep-out-is-a-file", SWEEP_CFG, r"--out .* exists and is not a folder", SWEEP, _a_file),
    Case("sweep-w-goal-nan", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--w-goal", "nan"], r"w_goal = nan "),
    Case("sweep-rollouts-float", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--rollouts", "2.5"],
         r"--rollouts: invalid int value: '2.5'"),
    # toy, modulation
    Case("toy-updates", ["toy", "--out", "{out}", "--updates", "0"], r"^saphari-jax toy: error: updates = 0 "),
    Case("toy-outputs", ["toy", "--out", "{out}"], r"already holds outputs \(metrics.json\).*--overwrite",
         setup=_outputs_only("metrics.json")),
    Case("modulation-dt", ["modulation", "--out", "{out}", "--dt", "0"], r"dt = 0.0 "),
    Case("toy-seed-negative", ["toy", "--out", "{out}", "--seed", "-1"], r"seed = -1 is out of range"),
    Case("modulation-start-two", ["modulation", "--out", "{out}", "--start", "0.2", "0.1"], r"--start: expected 3 arguments"),
    Case("modulation-start-inside", ["modulation", "--out", "{out}", "--start", "0.2", "0.01", "0.1"],
         r"start \[0.2, 0.01, 0.1\] .*inside obstacle"),
]


# cases run in a fresh process each: every command, argparse's refusals, a config file, a checkpoint
FRESH = ("rollouts-zero", "unknown-flag", "invalid-json", "flipped-byte", "sweep-empty-grid", "sweep-cpu-devices",
         "toy-updates", "modulation-dt")


def _driver(jobs: dict, cache: Path, folder: Path) -> dict:
    """name -> CompletedProcess-like results of `tests/cli_driver.py` running `jobs` in one process."""
    jobs_path, results_path = folder / "jobs.json", folder / "results.json"
    jobs_path.write_text(json.dumps({k: [str(a) for a in v] for k, v in jobs.items()}))
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "cli_driver.py"), str(jobs_path), str(results_path)],
                       capture_output=True, text=True, timeout=900, env=_env(cache), cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    return {k: subprocess.CompletedProcess(jobs[k], v["returncode"], v["stdout"], v["stderr"])
            for k, v in json.loads(results_path.read_text()).items()}


@pytest.fixture(scope="module")
def outcomes(finished, tmp_path_factory):
    """case id -> (CompletedProcess, snapshot before, work folder); the `FRESH` cases run 4 at a
    time beside the one process running all the others (all refused before anything compiles)."""
    from concurrent.futures import ThreadPoolExecutor

    done, tiny, cache = finished
    jobs = {}
    for case in CASES:
        work = tmp_path_factory.mktemp(case.id) / "work"  # everything the case may not touch
        work.mkdir()
        out, cfg = work / "out", work / "cfg.json"
        if case.config is not None:
            cfg.write_text(case.config if isinstance(case.config, str) else json.dumps(case.config))
        if case.setup is not None:
            case.setup(out, done)
        fill = {"{out}": str(out), "{cfg}": str(cfg), "{tiny}": str(tiny)}
        argv = [fill.get(a, a).replace("{out}", str(out)) for a in case.argv]
        jobs[case.id] = (argv, _snapshot(work), work)
    shared = {k: argv for k, (argv, _, _) in jobs.items() if k not in FRESH}
    with ThreadPoolExecutor(max_workers=4) as pool:
        in_one = pool.submit(_driver, shared, cache, tmp_path_factory.mktemp("driver"))
        futures = {k: pool.submit(_cli, jobs[k][0], cache) for k in FRESH}
        done_all = {**{k: f.result() for k, f in futures.items()}, **in_one.result()}
    return {k: (done_all[k], before, work) for k, (_, before, work) in jobs.items()}


def test_fresh_cases_exist():
    assert set(FRESH) <= {c.id for c in CASES}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_refused_in_one_line(case, outcomes):
    r, before, work = outcomes[case.id]
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-2000:]
    assert re.search(case.match, lines[0]), lines[0]
    assert _snapshot(work) == before  # nothing created, changed or removed


def test_read_only_out_is_refused(tmp_path, finished):
    _, tiny, cache = finished
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        if os.access(out, os.W_OK):
            pytest.skip("running as a user whom a read-only folder does not stop (root)")
        r = _cli(["push", "--config", tiny, "--out", out / "run"], cache)
        assert r.returncode == 2 and "not writable" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    finally:
        out.chmod(0o755)


def test_resume_of_a_finished_run_prints_its_results(tmp_path, finished):
    """--resume on a completed run: its results line, exit 0, no file rewritten, orphan temporaries gone."""
    done, tiny, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    before = _snapshot(out)
    (out / "tmpk3j2x9_a.tmp.npz").write_bytes(b"half a checkpoint")  # a write killed before its rename
    r = _cli(["push", "--config", tiny, "--out", out, "--resume", "--no-progress"], cache)
    assert r.returncode == 0, r.stderr
    assert "finished earlier" in r.stdout and re.search(r"^push: cost \S+ -> \S+", r.stdout, re.M), r.stdout
    assert _snapshot(out) == before  # the orphan removed, nothing else touched


def test_overwrite_replaces_the_outputs(tmp_path, finished):
    """--overwrite reruns into a folder holding a finished run: same table, fresh files, others kept."""
    done, tiny, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    (out / "notes.txt").write_text("mine\n")
    (out / "velocity_seed7.png").write_text("an earlier --per-seed figure\n")
    old = _snapshot(out)
    r = _cli(["push", "--config", tiny, "--out", out, "--overwrite", "--no-progress"], cache)
    assert r.returncode == 0, r.stderr
    new = _snapshot(out)
    assert new["notes.txt"] == old["notes.txt"]  # not one of push's outputs
    assert "velocity_seed7.png" not in new  # one of them, from the earlier run: removed
    assert new["updates.csv"][0] == old["updates.csv"][0]  # same config, same table
    for name in ("metrics.json", "updates.csv", "checkpoint.npz"):
        assert new[name][1] != old[name][1], name  # written again


def test_overwrite_replaces_a_sweep(tmp_path, finished):
    """A sweep refuses a folder of a finished push run's checkpoint, and replaces it with --overwrite."""
    done, _, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    cfg = tmp_path / "sweep.json"
    cfg.write_text(json.dumps(SWEEP))
    argv = ["sweep", "--config", cfg, "--out", out, "--no-progress", "--no-plots"]
    r = _cli(argv, cache)
    assert r.returncode == 2 and "checkpoint of another run" in r.stderr, r.stderr
    r = _cli(argv + ["--overwrite"], cache)
    assert r.returncode == 0, r.stderr
    assert (out / "results.csv").exists() and (out / "metrics.json").exists()  # push's files are not the sweep's
