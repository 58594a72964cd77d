"""Bad inputs through the real command line: refused before any compile, in one line, exit 2.

Every case runs the `saphari-jax` command line and checks: exit code 2, exactly one
non-empty line on stderr that names the problem, no traceback, and nothing in the case's
folder (the config file, a pre-existing --out) created, changed or removed. The cases in
`FRESH` (one per command and per kind of refusal) each run `python -m saphari_jax.cli` in
a process of their own, so what a fresh start prints is checked too; the others run one
after another in one process (`tests/cli_driver.py`), which saves a Python start and a JAX
import per case.
The checkpoint cases start from a copy of one finished tiny run on the native backend
(the module fixture, about 10 s); every other case stops before anything is built, but
the one whose edited checkpoint is refused when its learners are loaded.
The tests after the table cover what a refusal cannot: the folder lock between live
processes (two runs started together, a lock left by a dead run), Ctrl-C, and which
temporary files a run deletes.
"""

import json
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import pytest

CLI = [sys.executable, "-m", "saphari_jax.cli"]
ROOT = Path(__file__).resolve().parents[1]
# 1 random seed, 0.3 s of pushing, 10 rollouts (2 updates) on MuJoCo C: compiles in seconds
TINY = {"seeds": [0], "total_rollouts": 10, "physics": {"duration": 0.3}, "demo_t_start": 0.1, "backend": "native"}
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


def _rewrite_checkpoint(out: Path, done: Path, edit: Callable[[dict, dict], None], seal: bool = True,
                        record: bool = False) -> None:
    """A copy of the finished run whose checkpoint entries / meta `edit` changed (rewritten as npz).

    With `seal` the edited file gets a fresh digest, as a deliberate edit would: what the
    run's value checks must then catch; without it the digest is the old one's. With `record`
    metrics.json records the fresh digest too.
    """
    from saphari_jax.engine import checkpoint

    _copy_finished(out, done)
    path = out / "checkpoint.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    edit(arrays, meta)
    if seal:
        meta[checkpoint.DIGEST] = checkpoint.digest(arrays, meta)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    if record:  # metrics.json as if written from the edited checkpoint
        metrics = json.loads((out / "metrics.json").read_text())
        metrics["checkpoint"]["digest"] = meta[checkpoint.DIGEST]
        (out / "metrics.json").write_text(json.dumps(metrics))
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


def _first_update_only(arrays, meta):
    """The finished run as its checkpoint after update 1 of 2 (an unfinished run)."""
    meta["rows"] = meta["rows"][:len(meta["rows"]) // meta["n_done"]]
    arrays[".n_rollouts"] = arrays[".n_rollouts"] // meta["n_done"]
    arrays[".n_updates"] = np.maximum(arrays[".n_updates"] - (meta["n_done"] - 1), 0)
    meta["n_done"] = 1


def _edited_xi_x(arrays, meta):
    """An unfinished checkpoint whose first learner was given another xi_x (by hand)."""
    _first_update_only(arrays, meta)
    arrays[".hyper.xi_x"] = arrays[".hyper.xi_x"].copy()
    arrays[".hyper.xi_x"][0] = 0.9


def _set(key, value, index=(0,)):
    """An edit of one entry of the checkpoint: `value` at `index` of `key`."""
    def edit(arrays, meta):
        arrays[key] = arrays[key].copy()
        arrays[key][index] = value
    return edit


def _unfinished(edit):
    def both(arrays, meta):
        _first_update_only(arrays, meta)
        edit(arrays, meta)
    return both


def _no_digest(arrays, meta):
    meta.pop("digest")


def _other_config(arrays, meta):
    """The checkpoint of a run of another config (its meta's config and hash), copied into the folder."""
    from experiments import inputs

    meta["config"] = dict(meta["config"], seeds=[7])
    meta["config_hash"] = inputs.config_hash(meta["config"])


def _nudged_theta(arrays, meta):
    """Another checkpoint of the same config: its attractors 1 mm apart."""
    arrays[".theta.theta_x"] = arrays[".theta.theta_x"] + 1e-3


def _locked(holder):
    """A folder holding the lock file of `holder` (a dict written as JSON, or a str written as is)."""
    def setup(out: Path, done: Path) -> None:
        out.mkdir()
        text = holder if isinstance(holder, str) else json.dumps(holder)
        (out / ".saphari-lock.json").write_text(text)
    return setup


# a live process on this host (the test's own) and a run on another host: neither is taken over
LIVE_HOLDER = {"host": socket.gethostname(), "pid": os.getpid(), "since": "2030-01-01T00:00:00+00:00"}
OTHER_HOST = {"host": "elsewhere.example", "pid": 4242, "since": "2030-01-02T03:04:05+00:00"}


def _a_folder_named(name):
    def setup(out: Path, done: Path) -> None:
        (out / name).mkdir(parents=True)
    return setup


def _fifo(out: Path, done: Path) -> None:
    out.mkdir()
    os.mkfifo(out / "cfg.fifo")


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
    Case("w-obj-nan", PUSH + ["--w-obj", "nan"], r"w_obj = nan is out of range; allowed: a number in \[0, "),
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
    Case("finished-without-resume", PUSH_TINY, r"holds this run, finished \(2 updates\); pass --resume to print its "
         r"results", setup=_copy_finished),
    # the fields that differ where the checkpoint records its config (`inputs.run_meta`), never a hash
    Case("another-runs-checkpoint", PUSH_TINY + ["--resume", "--rollouts", "20"],
         r"holds (another run \(finished\) with total_rollouts=10; this one has total_rollouts=20|the checkpoint "
         r"of another run( \(finished\))?)", setup=_copy_finished),
    Case("flipped-byte", PUSH_TINY + ["--resume"], r"checkpoint .* is damaged", setup=_flip_byte),
    Case("truncated-checkpoint", PUSH_TINY + ["--resume"], r"checkpoint .* is damaged", setup=_truncate),
    Case("foreign-checkpoint", PUSH_TINY + ["--resume"], r"is damaged or not a checkpoint", setup=_foreign_checkpoint),
    Case("nan-theta", PUSH_TINY + ["--resume"], r"\.theta\.theta_x holds 1 non-finite value",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _nan_theta)),
    Case("cut-rows", PUSH_TINY + ["--resume"], r"\d+ rows for 2 updates of \d+ learner",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _cut_rows)),
    Case("unfinished-without-resume", PUSH_TINY, r"holds this run, unfinished \(1 of 2 updates done\); --resume "
         r"continues it", setup=lambda out, done: _rewrite_checkpoint(out, done, _first_update_only)),
    Case("edited-hyper", PUSH_TINY + ["--resume"], r"learner 0 \(.*seed 0\) learned with xi_x = 0.9, but this run's "
         r"config gives xi_x = 0.04", setup=lambda out, done: _rewrite_checkpoint(out, done, _edited_xi_x)),
    # checkpoint integrity: the digest, then the learned values of a re-sealed edit, then metrics.json's record
    Case("edited-without-digest", PUSH_TINY + ["--resume"], r"checkpoint .* does not match its digest",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _unfinished(_set(".hyper.xi_x", 0.9)), seal=False)),
    Case("n-updates-edited", PUSH_TINY + ["--resume"], r"\.n_updates = \[9, 0\] is out of range; allowed: ints in "
         r"\[0, 1\]", setup=lambda out, done: _rewrite_checkpoint(out, done, _unfinished(_set(".n_updates", 9)))),
    Case("n-rollouts-edited", PUSH_TINY + ["--resume"], r"\.n_rollouts = \[15, 10\]; allowed: 10 for every",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _set(".n_rollouts", 15))),
    Case("theta-p-not-psd", PUSH_TINY + ["--resume"], r"\.theta\.theta_p\[0, 2\]: smallest eigenvalue -500 < 0",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _set(".theta.theta_p", -500 * np.eye(3), (0, 2)))),
    Case("theta-p-asymmetric", PUSH_TINY + ["--resume"], r"\.theta\.theta_p: not symmetric",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _set(".theta.theta_p", 50.0, (0, 1, 0, 2)))),
    Case("theta-p-too-stiff", PUSH_TINY + ["--resume"], r"stiffness eigenvalue of 1e\+09 N/m; allowed: at most",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _set(".theta.theta_p", 1e9 * np.eye(3), (1, 4)))),
    Case("theta-x-huge", PUSH_TINY + ["--resume"], r"\.theta\.theta_x holds an attractor 1e\+300 m from the origin",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _unfinished(_set(".theta.theta_x", 1e300,
                                                                                 (0, 3, 1))))),
    Case("checkpoint-without-digest", PUSH_TINY + ["--resume"], r"records no digest of its content",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _no_digest, seal=False)),
    Case("finished-other-checkpoint", PUSH_TINY + ["--resume"], r"checkpoint.npz does not belong to the run "
         r"metrics.json records: metrics.json records checkpoint digest [0-9a-f]{12}\.\.\., the checkpoint has",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _nudged_theta)),
    Case("render-other-config", ["render", "{out}"], r"^saphari-jax render: error: .*checkpoint.npz does not belong "
         r"to the run metrics.json records: metrics.json has seeds=\[0\], the checkpoint seeds=\[7\]",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _other_config)),
    Case("render-other-checkpoint", ["render", "{out}"], r"metrics.json records checkpoint digest",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _nudged_theta)),
    Case("render-edited", ["render", "{out}"], r"^saphari-jax render: error: checkpoint .* does not match its digest",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _nudged_theta, seal=False)),
    Case("render-not-psd", ["render", "{out}"], r"not this run's checkpoint: .*smallest eigenvalue",
         setup=lambda out, done: _rewrite_checkpoint(out, done, _set(".theta.theta_p", -500 * np.eye(3), (0, 2)),
                                                 record=True)),
    Case("checkpoint-is-a-folder", PUSH_TINY + ["--resume"], r"checkpoint.npz is not a file",
         setup=_a_folder_named("checkpoint.npz")),
    Case("checkpoint-is-a-folder-overwrite", PUSH_TINY + ["--overwrite"], r"checkpoint.npz is not a file",
         setup=_a_folder_named("checkpoint.npz")),
    Case("output-is-a-folder", PUSH_TINY + ["--overwrite"], r"metrics.json is a folder where the run writes a file",
         setup=_a_folder_named("metrics.json")),
    Case("out-under-proc", ["push", "--out", "/proc/saphari-out", "--config", "{tiny}"], r"lies under /proc"),
    Case("out-under-sys", ["push", "--out", "/sys/saphari-out", "--config", "{tiny}"], r"lies under /sys"),
    Case("out-under-dev", ["push", "--out", "/dev/saphari-out", "--config", "{tiny}"], r"lies under /dev"),
    Case("out-proc-itself", ["push", "--out", "/proc", "--config", "{tiny}"], r"--out '/proc' lies under /proc"),
    # push: a folder another run holds
    Case("held-by-live-run", PUSH_TINY, r"is held by another run \(pid \d+ on host .*, since 2030-01-01T00:00:00"
         r"\+00:00\); wait for it to end or choose another --out$", setup=_locked(LIVE_HOLDER)),
    Case("held-by-other-host", PUSH_TINY, r"held by another run \(pid 4242 on host elsewhere.example, since "
         r"2030-01-02T03:04:05\+00:00\).*once that run is gone, remove .*\.saphari-lock\.json",
         setup=_locked(OTHER_HOST)),
    Case("held-with-resume", PUSH_TINY + ["--resume"], r"is held by another run", setup=_locked(LIVE_HOLDER)),
    Case("held-with-overwrite", PUSH_TINY + ["--overwrite"], r"is held by another run", setup=_locked(OTHER_HOST)),
    Case("held-by-a-foreign-lock", PUSH_TINY, r"held by another run \(a lock file this program did not write\)",
         setup=_locked("not json")),
    # repeated flags: refused, never replaced or appended
    Case("seeds-twice", PUSH + ["--seeds", "1", "2", "--seeds", "3"], r"argument --seeds: given twice; give --seeds "
         r"once with all its values"),
    Case("rollouts-alias-twice", PUSH + ["--rollouts", "10", "--total-rollouts", "20"],
         r"argument --total-rollouts/--rollouts: given twice"),
    Case("rollouts-twice", PUSH + ["--rollouts", "10", "--rollouts", "10"], r"--rollouts: given twice"),
    Case("duration-twice", PUSH + ["--duration", "1", "--duration", "2"], r"argument --duration: given twice"),
    Case("xi-x-twice", PUSH + ["--xi-x", "0.01", "--xi-x", "0.02"], r"argument --xi-x: given twice"),
    Case("backend-twice", PUSH + ["--backend", "mjx", "--backend", "native"], r"argument --backend: given twice"),
    Case("out-twice", PUSH + ["--out", "{out}"], r"^saphari-jax push: error: argument --out: given twice; give --out "
         r"once"),
    Case("config-twice", PUSH_TINY + ["--config", "{tiny}"], r"argument --config: given twice"),
    Case("resume-twice", PUSH_TINY + ["--resume", "--resume"], r"argument --resume: given twice"),
    Case("no-progress-twice", PUSH_TINY + ["--no-progress"], r"argument --no-progress: given twice"),
    Case("render-out-twice", ["render", "{out}", "--out", "a.mp4", "--out", "b.mp4"],
         r"^saphari-jax render: error: argument --out: given twice"),
    Case("render-seed-twice", ["render", "{out}", "--seed", "0", "--seed", "1"], r"argument --seed: given twice"),
    Case("bench-tag-twice", ["bench", "--out", "{out}", "--tag", "a", "--tag", "b"],
         r"^saphari-jax bench: error: argument --tag: given twice"),
    Case("sweep-out-twice", ["sweep", "--out", "{out}", "--out", "{out}", "--xi-x", "0.01"],
         r"argument --out: given twice"),
    Case("modulation-out-twice", ["modulation", "--out", "{out}", "--out", "{out}"], r"argument --out: given twice"),
    Case("config-empty-name", PUSH + ["--config", ""], r"^saphari-jax push: error: --config '' is out of range; "
         r"allowed: the name of a JSON file"),
    Case("sweep-config-empty-name", ["sweep", "--out", "{out}", "--config", "", "--xi-x", "0.01"],
         r"^saphari-jax sweep: error: --config '' is out of range"),
    Case("sweep-file-base-value-under-a-flag", SWEEP_CFG + ["--decay", "0.9"], r"sweep config '.*cfg.json': "
         r"base.decay = 7 is out of range; allowed: a number in \(0, 1\] \(the flag replaces it, but the file's "
         r"value is checked too\)", dict(SWEEP, base=dict(SWEEP["base"], decay=7))),
    Case("sweep-file-axis-value-under-a-flag", SWEEP_CFG + ["--xi-x", "0.02"], r"grid\['xi_x'\] = -1 is out of "
         r"range", dict(SWEEP, grid={"xi_x": [0.01, -1]})),
    Case("sweep-file-seeds-under-a-flag", SWEEP_CFG + ["--seeds", "1"], r"seeds = \[0, 0\] is out of range",
         dict(SWEEP, seeds=[0, 0])),
    Case("push-file-value-under-a-flag", PUSH_CFG + ["--xi-x", "0.02"], r"^saphari-jax push: error: push config "
         r"'.*cfg.json': xi_x = -1 is out of range; allowed: a number in \[0, 1\] m \(the flag replaces it, but the "
         r"file's value is checked too\)", '{"xi_x": -1}'),
    Case("render-out-a-folder", ["render", "{out}", "--out", "{out}"], r"^saphari-jax render: error: --out = .* is "
         r"a folder; allowed: a video file name ending in .mp4", setup=_copy_finished),
    # push: the config file's size, nesting and keys; the number of seeds
    Case("config-duplicate-key", PUSH_CFG, r"gives the key 'seeds' twice in one object",
         '{"seeds": [0], "seeds": [1]}'),
    Case("config-duplicate-nested-key", PUSH_CFG, r"gives the key 'duration' twice",
         '{"physics": {"duration": 0.3, "duration": 1.0}}'),
    Case("config-too-deep", PUSH_CFG, r"nests objects and lists 40 deep; allowed: at most 16", "[" * 40 + "]" * 40),
    Case("config-far-too-deep", PUSH_CFG, r"nests objects and lists too deep to read; allowed: at most 16",
         "[" * 5000 + "]" * 5000),
    Case("config-unterminated-escapes", PUSH_CFG, r"is not valid JSON \(Unterminated string", '"' + '\\"' * 300_000),
    Case("config-too-deep-inside", PUSH_CFG, r"nests objects and lists 20 deep",
         '{"physics": {"scene": ' + "[" * 18 + "]" * 18 + "}}"),
    Case("config-brackets-in-strings", PUSH_CFG, r"unknown key\(s\) \['\[\[\[", json.dumps({"[" * 40: 1})),
    Case("config-too-big", PUSH_CFG, r"is 2.\d MB; allowed: at most 1 MB", json.dumps({"seeds": list(range(300_000))})),
    Case("config-huge-int", PUSH_CFG, r"is not valid JSON \(Exceeds the limit", '{"seeds": [1' + "0" * 5000 + "]}"),
    Case("config-empty-file", PUSH_CFG, r"is not valid JSON", ""),
    Case("config-trailing-text", PUSH_CFG, r"is not valid JSON \(Extra data", '{"seeds": [0]} {}'),
    Case("config-byte-order-mark", PUSH_CFG, r"is not valid JSON", "\ufeff{}"),
    Case("config-dev-zero", PUSH + ["--config", "/dev/zero"], r"--config '/dev/zero' is not a file"),
    Case("config-fifo-without-writer", PUSH + ["--config", "{out}/cfg.fifo"], r"cfg.fifo' is not valid JSON",
         setup=_fifo),
    Case("seeds-too-many", PUSH_CFG, r"seeds = \[0, 1, 2, .* at most 4096 distinct ints",
         {"seeds": list(range(4097))}),
    # sweep
    Case("sweep-base-twice", SWEEP_CFG + ["--base", "demo_t_move=0.8", "--base", "demo_t_move=0.9"],
         r"--base demo_t_move=\.\.\. given twice", SWEEP),
    Case("sweep-base-and-axis", SWEEP_CFG + ["--base", "xi_x=0.01", "--xi-x", "0.02", "0.03"],
         r"--base 'xi_x=0.01': xi_x is also set by its own flag", SWEEP),
    Case("sweep-cpu-devices-zero-print", SWEEP_CFG + ["--cpu-devices", "0", "--print-config"],
         r"--cpu-devices = 0 is out of range", SWEEP),
    Case("modulation-t-final-below-dt", ["modulation", "--out", "{out}", "--dt", "0.5", "--t-final", "0.1"],
         r"t_final = 0.1 is out of range; allowed: at least two RK4 steps"),
    Case("sweep-num-processes-alone", SWEEP_CFG + ["--num-processes", "2"],
         r"--num-processes = 2 means something only with --distributed", SWEEP),
    Case("sweep-coordinator-alone", SWEEP_CFG + ["--coordinator", "h:1"], r"--coordinator = 'h:1' .*--distributed",
         SWEEP),
    Case("sweep-coordinator-no-port", SWEEP_CFG + ["--distributed", "--coordinator", "bogus"],
         r"^saphari-jax sweep: error: --coordinator = 'bogus': no host; allowed: HOST:PORT", SWEEP),
    Case("sweep-coordinator-port-zero", SWEEP_CFG + ["--distributed", "--coordinator", "node0:0"],
         r"--coordinator = 'node0:0': port '0' is out of range; allowed: HOST:PORT .*\[1, 65535\]", SWEEP),
    Case("sweep-coordinator-port-big", SWEEP_CFG + ["--distributed", "--coordinator", "10.0.0.1:70000"],
         r"--coordinator = '10.0.0.1:70000': port '70000' is out of range", SWEEP),
    Case("sweep-coordinator-no-host", SWEEP_CFG + ["--distributed", "--coordinator", ":1234"],
         r"--coordinator = ':1234': no host", SWEEP),
    Case("sweep-coordinator-bad-ipv6", SWEEP_CFG + ["--distributed", "--coordinator", "[::zz]:1234"],
         r"--coordinator = '\[::zz\]:1234': no host", SWEEP),
    Case("sweep-process-id-too-big", SWEEP_CFG + ["--distributed", "--num-processes", "2", "--process-id", "2"],
         r"--process-id = 2 is out of range; allowed: an int in \[0, 1\] \(--num-processes is 2\)", SWEEP),
    Case("sweep-process-id-without-count", SWEEP_CFG + ["--distributed", "--process-id", "1"],
         r"--process-id = 1 needs --num-processes", SWEEP),
    Case("sweep-num-processes-zero", SWEEP_CFG + ["--distributed", "--num-processes", "0"],
         r"--num-processes = 0 is out of range", SWEEP),
    Case("sweep-process-id-alone", SWEEP_CFG + ["--process-id", "0"], r"--process-id = 0 .*--distributed", SWEEP),
    Case("push-demo-after-the-rollout", PUSH + ["--demo-t-start", "50", "--duration", "5"],
         r"demo_t_start = 50.0 is out of range; .*inside the rollout"),
    Case("push-weight-overflows", PUSH + ["--w-acc", "1e308"], r"w_acc = 1e\+308 is out of range"),
    Case("push-native-float32", PUSH + ["--backend", "native", "--precision", "float32"],
         r"physics.precision = 'float32' .*float64 on the native backend"),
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
    Case("sweep-over-modulation-outputs", SWEEP_CFG, r"holds the outputs of another command's run \(fig1a.png, "
         r"metrics.json\); pass --overwrite to replace all of them", SWEEP, _outputs_only("fig1a.png", "metrics.json")),
    Case("toy-over-sweep-outputs", ["toy", "--out", "{out}"], r"^saphari-jax toy: error: results folder .* holds the "
         r"outputs of another command's run \(summary.json\)", setup=_outputs_only("summary.json")),
    Case("push-over-sweep-outputs-overwrite-dir", PUSH_TINY + ["--overwrite"], r"final_cost.png is a folder",
         setup=_a_folder_named("final_cost.png")),
    Case("sweep-out-is-a-file", SWEEP_CFG, r"--out .* exists and is not a folder", SWEEP, _a_file),
    Case("sweep-w-goal-nan", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--w-goal", "nan"], r"w_goal = nan "),
    Case("sweep-rollouts-float", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--rollouts", "2.5"],
         r"--rollouts: invalid int value: '2.5'"),
    Case("sweep-seeds-too-many", SWEEP_CFG, r"seeds = \[0, 1, .* at most 4096 distinct",
         dict(SWEEP, seeds=list(range(4097)))),
    Case("sweep-config-duplicate-key", SWEEP_CFG, r"gives the key 'grid' twice",
         '{"grid": {"xi_x": [0.01]}, "grid": {"xi_x": [0.02]}, "seeds": [0]}'),
    Case("sweep-axis-twice", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--xi-x", "0.02"],
         r"^saphari-jax sweep: error: argument --xi-x: given twice"),
    Case("sweep-seeds-twice", ["sweep", "--out", "{out}", "--xi-x", "0.01", "--seeds", "0", "--seeds", "1"],
         r"argument --seeds: given twice"),
    Case("sweep-out-under-proc", ["sweep", "--out", "/proc/saphari-sweep", "--config", "{cfg}"], r"lies under /proc",
         SWEEP),
    Case("sweep-held", SWEEP_CFG, r"is held by another run \(pid 4242 on host elsewhere.example", SWEEP,
         _locked(OTHER_HOST)),
    Case("sweep-checkpoint-is-a-folder", SWEEP_CFG, r"checkpoint.npz is not a file", SWEEP,
         _a_folder_named("checkpoint.npz")),
    Case("sweep-push-checkpoint", SWEEP_CFG + ["--resume"], r"holds (another run \(finished\): a push; this one is a "
         r"sweep|the checkpoint of another run)", SWEEP, _copy_finished),
    # toy, modulation
    Case("toy-updates", ["toy", "--out", "{out}", "--updates", "0"], r"^saphari-jax toy: error: updates = 0 "),
    Case("toy-outputs", ["toy", "--out", "{out}"], r"already holds outputs \(metrics.json\).*--overwrite",
         setup=_outputs_only("metrics.json")),
    Case("modulation-dt", ["modulation", "--out", "{out}", "--dt", "0"], r"dt = 0.0 "),
    Case("toy-seed-negative", ["toy", "--out", "{out}", "--seed", "-1"], r"seed = -1 is out of range"),
    Case("modulation-start-two", ["modulation", "--out", "{out}", "--start", "0.2", "0.1"], r"--start: expected 3 arguments"),
    Case("toy-updates-twice", ["toy", "--out", "{out}", "--updates", "1", "--updates", "2"],
         r"^saphari-jax toy: error: argument --updates: given twice"),
    Case("toy-held", ["toy", "--out", "{out}"], r"^saphari-jax toy: error: results folder .* is held by another run "
         r"\(pid \d+ on host", setup=_locked(LIVE_HOLDER)),
    Case("toy-out-under-sys", ["toy", "--out", "/sys/saphari-toy"], r"lies under /sys"),
    Case("toy-output-is-a-folder", ["toy", "--out", "{out}", "--overwrite"], r"metrics.json is a folder",
         setup=_a_folder_named("metrics.json")),
    Case("modulation-held", ["modulation", "--out", "{out}"], r"held by another run", setup=_locked(OTHER_HOST)),
    Case("modulation-dt-twice", ["modulation", "--out", "{out}", "--dt", "0.01", "--dt", "0.02"],
         r"argument --dt: given twice"),
    Case("modulation-start-overflows", ["modulation", "--out", "{out}", "--start", "1e308", "0", "0"],
         r"^saphari-jax modulation: error: start = \[1e\+308, 0.0, 0.0\] is out of range; allowed: 3 finite "
         r"numbers in \[-100, 100\] m"),
    Case("modulation-start-inside", ["modulation", "--out", "{out}", "--start", "0.2", "0.01", "0.1"],
         r"start \[0.2, 0.01, 0.1\] .*inside obstacle"),
]


# cases run in a fresh process each: every command, argparse's refusals, a config file, a checkpoint
FRESH = ("rollouts-zero", "unknown-flag", "invalid-json", "flipped-byte", "sweep-empty-grid", "sweep-cpu-devices",
         "toy-updates", "modulation-dt", "held-by-live-run", "seeds-twice")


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


# (environment overrides, argv, exit code, regex of the one stderr line or, for exit 0, of stdout); "{file}"
# is a file, "{cache}" the tests' compilation cache; None removes a variable
ENV_CASES = {
    "mujoco-gl-bogus": ({"MUJOCO_GL": "bogus"}, ["push", "--print-config"], 2,
                        r"^saphari-jax: error: MUJOCO_GL = 'bogus' is out of range; allowed: egl, osmesa"),
    "mujoco-gl-bogus-help": ({"MUJOCO_GL": "bogus"}, ["--help"], 0, r"^usage: saphari-jax "),
    "mujoco-gl-bogus-push-help": ({"MUJOCO_GL": "bogus"}, ["push", "--help"], 0, r"^usage: saphari-jax push "),
    "jax-platforms-unknown": ({"JAX_PLATFORMS": "bogus"}, ["push", "--print-config"], 2,
                              r"^saphari-jax push: error: JAX_PLATFORMS = 'bogus': JAX cannot start it on this machine"),
    "jax-platforms-cuda-help": ({"JAX_PLATFORMS": "cuda"}, ["sweep", "--help"], 0, r"^usage: saphari-jax sweep "),
    "jax-cache-a-file": ({"JAX_COMPILATION_CACHE_DIR": "{file}"}, ["push", "--print-config"], 2,
                         r"^saphari-jax push: error: JAX_COMPILATION_CACHE_DIR = '.*': the compilation cache folder .* "
                         r"exists and is not a folder"),
    "saphari-cache-under-a-file": ({"JAX_COMPILATION_CACHE_DIR": None, "SAPHARI_JAX_CACHE_DIR": "{file}/jax"},
                                   ["push", "--print-config"], 2, r"^saphari-jax push: error: SAPHARI_JAX_CACHE_DIR = "
                                   r"'.*/jax': the compilation cache folder .* cannot be written"),
    "xdg-cache-under-proc": ({"JAX_COMPILATION_CACHE_DIR": None, "XDG_CACHE_HOME": "/proc/saphari"},
                             ["push", "--print-config"], 2, r"^saphari-jax push: error: XDG_CACHE_HOME = '/proc/saphari': "
                             r"the compilation cache folder .* lies on a kernel file system"),
}


@pytest.mark.parametrize("name", sorted(ENV_CASES))
def test_bad_environment_is_one_line(name, tmp_path):
    """A variable mujoco or JAX reads, out of range: one line naming it, exit 2; --help works regardless."""
    env, argv, rc, match = ENV_CASES[name]
    (tmp_path / "f").write_text("a file\n")
    full = _env(tmp_path / "cache")
    for k, v in env.items():
        if v is None:
            full.pop(k, None)
        else:
            full[k] = v.replace("{file}", str(tmp_path / "f"))
    r = subprocess.run(CLI + argv, capture_output=True, text=True, timeout=300, env=full, cwd=tmp_path)
    assert r.returncode == rc and "Traceback" not in r.stderr, (r.returncode, r.stderr[-2000:])
    if rc == 0:
        assert re.search(match, r.stdout), r.stdout[:500]
    else:
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and re.search(match, lines[0]), r.stderr[-2000:]


def test_a_gpu_platform_without_a_gpu_is_one_line(tmp_path):
    import jax

    if any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("this machine has a GPU")
    r = subprocess.run(CLI + ["push", "--print-config"], capture_output=True, text=True, timeout=300,
                       env=dict(_env(tmp_path / "cache"), JAX_PLATFORMS="cuda"), cwd=tmp_path)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr[-2000:]
    assert re.search(r"^saphari-jax push: error: JAX_PLATFORMS = 'cuda': JAX cannot start it on this machine", lines[0])


def test_help_examples_work_in_the_order_typed():
    """The examples a newcomer types one after another: the quick tries write different folders, the render
    example does not ask for the push.mp4 a push run has just written, and --total-rollouts says its rule."""
    import argparse

    from experiments import push, sweep
    from saphari_jax import cli

    def outs(text, command):
        return [re.search(r"--out (\S+)", line).group(1) for line in text.splitlines()
                if line.strip().startswith(f"saphari-jax {command} ") and "--out" in line and "--config" not in line]

    tries = outs(push.EXAMPLES, "push") + outs(sweep.EXAMPLES, "sweep")
    assert len(tries) == 2 and len(set(tries)) == 2, tries
    render_lines = [line for line in cli.EXAMPLES.splitlines() if "saphari-jax render" in line]
    assert render_lines and all("--seed" in line or "--overwrite" in line for line in render_lines), render_lines
    p = argparse.ArgumentParser()
    push.add_arguments(p)
    text = " ".join(p.format_help().split())
    assert "an integer --n-rollouts plus a multiple of --n-rollouts minus --n-reuse" in text
    assert "default 1000; an integer from" not in text
    with pytest.raises(ValueError, match=r"total_rollouts = 0 is out of range; allowed: an integer --n-rollouts "
                       r"plus a multiple of --n-rollouts minus --n-reuse"):
        push.PushConfig.from_dict({"total_rollouts": 0}).validate()


# a run whose disk fills while it writes its figures: savefig of learning_curve.png fails as a full disk would
FULL_DISK_RUN = """
import errno, sys
import matplotlib.figure
save = matplotlib.figure.Figure.savefig
def full(self, fname, *a, **kw):
    if str(fname).endswith("learning_curve.png"):
        raise OSError(errno.ENOSPC, "No space left on device", str(fname))
    return save(self, fname, *a, **kw)
matplotlib.figure.Figure.savefig = full
from saphari_jax import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def test_full_disk_is_one_line_and_resume_completes(tmp_path, finished):
    """A write refused for want of room: one line naming the file and the checkpoint, exit 1; the
    checkpoint stays intact and --resume writes every output."""
    from experiments import report

    _, tiny, cache = finished
    out = tmp_path / "out"
    argv = ["push", "--config", str(tiny), "--out", str(out), "--no-progress", "--no-video"]
    r = subprocess.run([sys.executable, "-c", FULL_DISK_RUN, *argv], capture_output=True, text=True, timeout=600,
                       env=_env(cache), cwd=ROOT)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert re.search(r"^saphari-jax push: error: cannot write .*learning_curve.png \(No space left on device\); "
                     r"the checkpoint .*checkpoint.npz is intact \(2 update\(s\)\): make room or fix the folder, "
                     r"then --resume completes the run$", lines[-1]), lines
    assert not (out / "learning_curve.png").exists()
    r = _cli(argv + ["--resume"], cache)
    assert r.returncode == 0, r.stderr[-2000:]
    assert all((out / f).is_file() for f in report.PUSH_FILES)


@pytest.mark.parametrize("delay", [0.2, 0.5, 1.0])
def test_ctrl_c_while_the_modules_load(delay, tmp_path):
    """Ctrl-C in the first seconds, while JAX and the commands load: one line, exit 130, never a traceback
    (nor a KeyboardInterrupt that JAX swallows, after which the command would go on)."""
    p = subprocess.Popen(CLI + ["push", "--print-config"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=_env(tmp_path / "cache"), cwd=tmp_path)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    lines = [line for line in err.splitlines() if line.strip()]
    if p.returncode == 0 and delay >= 1.0 and not err:  # a machine that loaded everything sooner
        pytest.skip("the command ended before the signal")
    if "init_import_site" in err:  # a loaded machine: the signal came while Python itself started, before any
        pytest.skip("the signal came before the interpreter ran the program")  # code of the program could run
    assert p.returncode == 130 and "Traceback" not in err and "Exception ignored" not in err, (p.returncode, err)
    assert len(lines) == 1 and re.fullmatch(r"saphari-jax( push)?: interrupted", lines[0]), err
    assert out == ""


def test_importing_the_package_leaves_ctrl_c_alone():
    """A program importing saphari_jax keeps Python's own KeyboardInterrupt (set first, as a terminal's Python
    has it: a shell's background job starts with SIGINT ignored, and Python then keeps it so)."""
    code = ("import signal; signal.signal(signal.SIGINT, signal.default_int_handler); import saphari_jax; "
            "assert signal.getsignal(signal.SIGINT) is signal.default_int_handler")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def _dead_pid() -> int:
    """The pid of a process that has ended (a fresh `true`, waited for)."""
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_resume_of_a_finished_run_prints_its_results(tmp_path, finished):
    """--resume on a completed run: its results line, exit 0, no file rewritten, orphan temporaries gone.

    Only the checkpoint's own temporary files of a writer that no longer runs are removed;
    the user's files that merely look alike stay.
    """
    done, tiny, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    mine = ["tmpuser.tmp.npz", "tmpk3j2x9_a.tmp.npz", ".saphari-tmp-notes.txt", "saphari-tmp-1-a.npz"]
    for name in mine:
        (out / name).write_text("the user's\n")
    (out / ".saphari-tmp-1-x1.npz").write_bytes(b"pid 1 runs: not an orphan")
    before = _snapshot(out)
    (out / f".saphari-tmp-{_dead_pid()}-k3j2x9_a.npz").write_bytes(b"half a checkpoint")  # killed before its rename
    r = _cli(["push", "--config", tiny, "--out", out, "--resume", "--no-progress"], cache)
    assert r.returncode == 0, r.stderr
    assert "finished earlier" in r.stdout and re.search(r"^push: cost \S+ -> \S+", r.stdout, re.M), r.stdout
    assert _snapshot(out) == before  # the orphan removed, nothing else touched (the lock file gone too)


def test_remove_orphans_deletes_only_its_own(tmp_path):
    from saphari_jax.engine import checkpoint

    dead = _dead_pid()
    orphans = [f".saphari-tmp-{dead}-abc_1.npz", f".saphari-tmp-{os.getpid()}-x.npz"]
    kept = ["tmpuser.tmp.npz", "tmp1.tmp.npz", ".saphari-tmp-1-a.npz", f".saphari-tmp-{dead}-a.b.npz",
            f".saphari-tmp-{dead}-.npz", f".saphari-tmp-{dead}-a.npz.bak", "checkpoint.npz"]
    for n in orphans + kept:
        (tmp_path / n).write_text("x")
    (tmp_path / f".saphari-tmp-{dead}-dir.npz").mkdir()
    kept.append(f".saphari-tmp-{dead}-dir.npz")
    assert checkpoint.remove_orphans(str(tmp_path)) == sorted(orphans)
    assert sorted(os.listdir(tmp_path)) == sorted(kept)
    checkpoint.save(str(tmp_path / "c.npz"), {"a": np.zeros(2)})
    assert sorted(os.listdir(tmp_path)) == sorted(kept + ["c.npz"])  # its temporary renamed into place
    assert checkpoint.is_temporary(".saphari-tmp-12-k3j2x9.npz") and not checkpoint.is_temporary("tmpab.tmp.npz")


def test_two_runs_started_together(tmp_path, finished):
    """Two runs into one new folder at once: one writes it, the other is refused in one line naming the holder."""
    _, tiny, cache = finished
    out = tmp_path / "out"
    argv = CLI + ["push", "--config", str(tiny), "--out", str(out), "--no-progress"]
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(cache),
                              cwd=ROOT) for _ in range(2)]
    res = [(p, *p.communicate(timeout=600)) for p in procs]
    ok = [(p, o, e) for p, o, e in res if p.returncode == 0]
    refused = [(p, o, e) for p, o, e in res if p.returncode != 0]
    assert len(ok) == 1 and len(refused) == 1, [(p.returncode, e[-1500:]) for p, o, e in res]
    (winner, out_w, _), (loser, _, err) = ok[0], refused[0]
    assert "Wrote" in out_w
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert loser.returncode == 2 and len(lines) == 1 and "Traceback" not in err, err
    # refused while the winner held the folder; or, had it started after the winner ended, by the finished run
    assert re.search(rf"is held by another run \(pid {winner.pid} on host |holds this run, finished", lines[0]), err
    assert not (out / ".saphari-lock.json").exists()
    names = sorted(os.listdir(out))
    assert "checkpoint.npz" in names and not [n for n in names if n.startswith(".")], names


def test_stale_lock_is_taken_over(tmp_path, finished):
    """A lock of a process that no longer runs here is taken over with a one-line note; the run goes on."""
    done, tiny, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    (out / ".saphari-lock.json").write_text(json.dumps({"host": socket.gethostname(), "pid": _dead_pid(),
                                                        "since": "2030-01-01T00:00:00+00:00"}))
    r = _cli(["push", "--config", tiny, "--out", out, "--resume", "--no-progress"], cache)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and re.search(r"note: results folder .* was held by a run that no longer runs \(pid \d+ "
                                         r"on host .*\); taking it over", lines[0]), r.stderr
    assert not (out / ".saphari-lock.json").exists()


def test_hold_folder(tmp_path):
    """The lock file: made atomically, naming host and pid; nested holds are one; released after the block."""
    from experiments import inputs

    out = tmp_path / "a" / "b"
    with inputs.hold_folder(str(out)):
        rec = json.loads((out / inputs.LOCK).read_text())
        assert rec["host"] == socket.gethostname() and rec["pid"] == os.getpid() and rec["since"]
        with inputs.hold_folder(str(out)):  # this process holds it already
            assert inputs.is_held(str(out))
        assert (out / inputs.LOCK).exists()
    assert not (tmp_path / "a").exists()  # the folders it made, left empty, are gone
    with inputs.hold_folder(str(tmp_path / "w"), writer=False):  # not process 0: holds nothing
        assert not (tmp_path / "w").exists()
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / inputs.LOCK).write_text(json.dumps(OTHER_HOST))
    with pytest.raises(ValueError, match="held by another run"), inputs.hold_folder(str(tmp_path / "c")):
        pass
    assert json.loads((tmp_path / "c" / inputs.LOCK).read_text()) == OTHER_HOST  # another's lock is left alone
    with pytest.raises(KeyError), inputs.hold_folder(str(tmp_path / "d")):
        (tmp_path / "d" / "result.txt").write_text("kept")
        raise KeyError("an error mid-run")
    assert os.listdir(tmp_path / "d") == ["result.txt"]  # released on an error; the run's files stay


def test_prepare_folder_names_the_fields_that_differ(tmp_path):
    from experiments import inputs
    from saphari_jax.engine import checkpoint

    cfg = {"total_rollouts": 20, "xi_x": 0.04, "physics": {"duration": 0.3}, "seeds": [0]}
    old = dict(cfg, total_rollouts=1000, physics={"duration": 1.0})
    path = str(tmp_path / inputs.CKPT)
    cases = [(old, 3, 200, r"holds another run \(unfinished: 3 of 200 updates\) with physics.duration=1.0, "
                           r"total_rollouts=1000; this one has physics.duration=0.3, total_rollouts=20; pass "
                           r"--overwrite"),
             (old, 200, 200, r"holds another run \(finished\) with physics"),
             ({"kind": "sweep", "base": cfg}, 1, None, r"holds another run: a sweep; this one is a push"),
             (cfg, 2, 4, r"holds this run, unfinished \(2 of 4 updates done\); --resume continues it")]
    for stored, n_done, n_tells, match in cases:
        checkpoint.save(path, {"a": np.zeros(2)}, meta={**inputs.run_meta(stored, n_tells), "n_done": n_done,
                                                         "rows": []})
        with pytest.raises(ValueError, match=match) as e:
            inputs.prepare_folder(str(tmp_path), cfg, resume=stored is not cfg, n_tells=4)
        assert inputs.config_hash(stored) not in str(e.value)
        assert not inputs.is_held(str(tmp_path)) and not (tmp_path / inputs.LOCK).exists()  # a refusal releases it
    meta = inputs.run_meta(cfg, 4)
    assert meta["config"] == cfg and meta["n_tells"] == 4
    assert inputs.config_diff({"a": {"b": 1}, "c": [1, 2]}, {"a": {"b": 2}, "c": (1, 2)}) == [("a.b", 1, 2)]


def test_learner_limits():
    from experiments import inputs

    assert inputs.grid_size({"xi_x": [1, 2, 3], "decay": [0.9, 0.99]}) == 6
    assert inputs.grid_size({"xi_x": list(range(10**4))} | {f"k{i}": [0, 1] for i in range(60)}) == 10**4 * 2**60
    inputs.check_learners(64, 64)
    with pytest.raises(ValueError, match=r"100 setting\(s\) x 50 seed\(s\) = 5000 learners; allowed: at most 4096"):
        inputs.check_learners(100, 50, where="sweep config: ")


def test_ctrl_c_line():
    """Ctrl-C: one line saying what the checkpoint holds, exit 130, no traceback."""
    import contextlib
    import io

    from experiments import inputs
    from saphari_jax.engine.parallel import Interrupted

    def main_raising(e):
        @inputs.one_line_errors("push")
        def main(args):
            raise e
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main(None)
        return rc, err.getvalue()

    for e, line in [(Interrupted(3, 10), "saphari-jax push: interrupted after update 3 of 10; the checkpoint is "
                                         "intact, --resume continues\n"),
                    (Interrupted(0, 10), "saphari-jax push: interrupted during update 1 of 10, before the first "
                                         "checkpoint; nothing to resume\n"),
                    (Interrupted(10, 10), "saphari-jax push: interrupted after update 10 of 10, the last; the "
                                          "checkpoint is intact, --resume writes the results\n"),
                    (KeyboardInterrupt(), "saphari-jax push: interrupted\n")]:
        assert main_raising(e) == (inputs.EXIT_INTERRUPTED, line)


def test_run_groups_interrupted_keeps_its_checkpoint(tmp_path, monkeypatch):
    """Ctrl-C in update 3 of 5: `Interrupted` says 2, and the checkpoint holds those 2 updates."""
    from typing import NamedTuple

    from saphari_jax.engine import checkpoint, parallel

    class State(NamedTuple):
        x: np.ndarray
        n_rollouts: np.ndarray
        n_updates: np.ndarray

    class CPI2(NamedTuple):
        cost: np.ndarray
        n_bad: np.ndarray

    class Info(NamedTuple):
        cpi2: CPI2
        eval_cost: np.ndarray
        diverged: np.ndarray
        eval_metrics: dict

    calls = []

    def update(states, cp, keys):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        s = len(states.x)
        return (State(states.x + 1, states.n_rollouts + 5, states.n_updates + 1),
                Info(CPI2(np.ones((s, 5)), np.zeros(s, int)), np.ones(s), np.zeros((s, 5), bool), {}))

    states = State(np.zeros(2), np.zeros(2, int), np.zeros(2, int))
    ckpt = str(tmp_path / "checkpoint.npz")
    group = parallel.Group(None, states, np.zeros(2), [0, 1], [{"seed": 0}, {"seed": 1}], batched_update=update)
    with pytest.raises(parallel.Interrupted) as e:
        parallel.run_groups([group], 5, ckpt, {"k": 1}, progress=False)
    assert (e.value.done, e.value.total) == (2, 5) and isinstance(e.value, KeyboardInterrupt)
    tree, meta = checkpoint.load(ckpt, states)
    assert meta["n_done"] == 2 and len(meta["rows"]) == 4 and list(tree.x) == [2.0, 2.0]
    assert os.listdir(tmp_path) == ["checkpoint.npz"]  # no temporary left


@pytest.mark.slow
def test_ctrl_c_during_a_run(tmp_path, finished):
    """SIGINT to a real run after its second checkpoint: one line, exit 130, an intact checkpoint, no lock left."""
    _, _, cache = finished
    cfg = tmp_path / "long.json"
    cfg.write_text(json.dumps(dict(TINY, total_rollouts=400)))
    out = tmp_path / "out"
    p = subprocess.Popen(CLI + ["push", "--config", str(cfg), "--out", str(out), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(cache), cwd=ROOT)
    ckpt, n_done, deadline = out / "checkpoint.npz", 0, time.time() + 600
    while p.poll() is None and n_done < 2 and time.time() < deadline:
        if ckpt.exists():
            with np.load(ckpt) as z:
                n_done = json.loads(bytes(z["__meta__"]).decode())["n_done"]
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=600)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 130 and len(lines) == 1 and "Traceback" not in err, err
    m = re.fullmatch(r"saphari-jax push: interrupted after update (\d+) of 80; the checkpoint is intact, --resume "
                     r"continues", lines[0])
    assert m, lines[0]
    with np.load(ckpt) as z:
        assert json.loads(bytes(z["__meta__"]).decode())["n_done"] == int(m.group(1)) >= 2
    assert sorted(os.listdir(out)) == ["checkpoint.npz"]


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
    """A sweep refuses a folder of a finished push run's checkpoint, and replaces all of its outputs with
    --overwrite: the folder is never half one run and half another."""
    done, _, cache = finished
    out = tmp_path / "out"
    shutil.copytree(done, out)
    cfg = tmp_path / "sweep.json"
    cfg.write_text(json.dumps(SWEEP))
    argv = ["sweep", "--config", cfg, "--out", out, "--no-progress", "--no-plots"]
    r = _cli(argv, cache)
    assert r.returncode == 2 and "another run" in r.stderr, r.stderr
    r = _cli(argv + ["--overwrite"], cache)
    assert r.returncode == 0, r.stderr
    assert (out / "results.csv").exists() and not (out / "metrics.json").exists()  # push's files replaced too
    assert not (out / "claims.md").exists() and not (out / "velocity.png").exists()
