"""`saphari-jax bench`: bad flags and folders refused before any compile; a smoke run writes its files.

The smoke run skips the MJX parts (their compile alone takes 30-40 s on 2 cores); the same
engine calls are exercised by tests/test_native.py. Every refusal case replaces the
measuring step (`bench.run`) by a failure, so a case that got past the checks fails here.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import bench
from saphari_jax import cli

ROOT = Path(__file__).resolve().parents[1]


def _no_run(*_a, **_k):
    raise AssertionError("bench got past its checks")


def _bench(argv, capsys):
    """(exit code, stdout, stderr) of `saphari-jax bench ARGV`."""
    try:
        rc = cli.main(["bench", *map(str, argv)])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def _strict_json(text):
    def refuse(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=refuse)


REFUSED = {  # name -> (argv, a word the line must hold)
    "batches_negative": (["--batches", "-4"], "--batches"),
    "batches_zero": (["--batches", "0", "16"], "--batches"),
    "batches_repeated_value": (["--batches", "16", "16"], "--batches"),
    "batches_huge": (["--batches", str(10**12)], "--batches"),
    "batches_not_int": (["--batches", "1.5"], "--batches"),
    "native_batches_zero": (["--native-batches", "0"], "--native-batches"),
    "learners_negative": (["--learners", "-1"], "--learners"),
    "scaling_k_zero": (["--scaling-k", "0"], "--scaling-k"),
    "scaling_n_too_long": (["--scaling-n", "20000"], "--scaling-n"),
    "arm_batches_zero": (["--arm-batches", "0"], "--arm-batches"),
    "repeats_zero": (["--repeats", "0"], "--repeats"),
    "repeats_negative": (["--repeats", "-3"], "--repeats"),
    "repeats_huge": (["--repeats", "100000"], "--repeats"),
    "duration_negative": (["--duration", "-1"], "--duration"),
    "duration_zero": (["--duration", "0"], "--duration"),
    "duration_nan": (["--duration", "nan"], "--duration"),
    "duration_inf": (["--duration", "inf"], "--duration"),
    "duration_below_a_step": (["--duration", "0.001"], "--duration"),
    "duration_too_long": (["--duration", "1000"], "--duration"),
    "update_duration_negative": (["--update-duration", "-5"], "--update-duration"),
    "update_k_one": (["--update-k", "1"], "--update-k"),
    "update_reuse_not_dividing": (["--update-reuse", "3"], "--update-reuse"),
    "update_reuse_negative": (["--update-reuse", "-1"], "--update-reuse"),
    "variants_repeated": (["--variants", "fast", "fast"], "--variants"),
    "variants_unknown": (["--variants", "nope"], "--variants"),
    "skip_unknown": (["--skip", "nope"], "--skip"),
    "precision_unknown": (["--precision", "float16"], "--precision"),
    "tag_parent": (["--tag", "../x"], "--tag"),
    "tag_slash": (["--tag", "a/b"], "--tag"),
    "tag_hidden": (["--tag", ".x"], "--tag"),
    "tag_empty": (["--tag", ""], "--tag"),
    "tag_glob": (["--tag", "*"], "--tag"),
    "tag_too_long": (["--tag", "x" * 65], "--tag"),
    "out_empty": (["--out", ""], "--out"),
    "unknown_flag": (["--batch", "4"], "--batch"),
}


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_bad_flags_are_refused_in_one_line(name, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench, "run", _no_run)
    argv, word = REFUSED[name]
    if "--out" not in argv:
        argv = ["--out", tmp_path / "out", *argv]
    rc, out, err = _bench(argv, capsys)
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err)
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench, "run", _no_run)
    f = tmp_path / "afile"
    f.write_text("mine")
    rc, _, err = _bench(["--out", f, "--tag", "t"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not a folder" in err, err
    assert f.read_text() == "mine"


def test_out_under_a_file_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench, "run", _no_run)
    f = tmp_path / "afile"
    f.write_text("mine")
    rc, _, err = _bench(["--out", f / "sub", "--tag", "t"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--out" in err, err


@pytest.mark.parametrize("tag", [None, "t"])
def test_earlier_results_are_not_replaced(tag, tmp_path, capsys, monkeypatch):
    """bench_<tag>.* of an earlier run are refused (the line names the file) and left as they were."""
    import jax

    monkeypatch.setattr(bench, "run", _no_run)
    stem = f"bench_{tag or jax.default_backend()}"
    (tmp_path / f"{stem}.md").write_text("earlier")
    rc, _, err = _bench(["--out", tmp_path] + (["--tag", tag] if tag else []), capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{stem}.md" in err and "--overwrite" in err
    assert (tmp_path / f"{stem}.md").read_text() == "earlier"
    assert sorted(os.listdir(tmp_path)) == [f"{stem}.md"]


def test_other_tags_and_files_do_not_block(tmp_path, capsys, monkeypatch):
    """Only this tag's two files count as earlier results."""
    ran = []
    monkeypatch.setattr(bench, "run", lambda *a: ran.append(a) or _no_run())
    for name in ("bench_other.json", "bench_t.json.bak", "notes.md"):
        (tmp_path / name).write_text("x")
    with pytest.raises(AssertionError, match="past its checks"):
        cli.main(["bench", "--out", str(tmp_path), "--tag", "t"])
    assert len(ran) == 1


def _recorder(out, overwrite=False):
    meta = {"tag": "t", "date": "d", "device": "cpu", "host": "h", "load_before": None, "versions": {},
            "precision": "float64", "command": "bench", "physics_dt_s": 0.002, "n_substeps": 5}
    rec = bench.Recorder(Path(out), "t", meta, overwrite=overwrite)
    rec.add(kind="throughput", part="d", what="w", variant="default", batch=1, physics_steps_per_s=1.0,
            ratio_vs_loop=float("nan"))
    return rec


def test_rows_are_written_once_at_the_end_in_strict_json(tmp_path, capsys):
    rec = _recorder(tmp_path / "out")
    assert not (tmp_path / "out").exists()  # a row is printed, not written
    assert _strict_json(capsys.readouterr().out)["ratio_vs_loop"] is None
    rec.write()
    assert sorted(os.listdir(tmp_path / "out")) == ["bench_t.json", "bench_t.md"]  # no temporary left
    assert _strict_json((tmp_path / "out" / "bench_t.json").read_text())["rows"][0]["ratio_vs_loop"] is None


def test_files_that_appear_during_a_run_are_kept(tmp_path):
    (tmp_path / "bench_t.json").write_text("another run")
    with pytest.raises(ValueError, match="bench_t.json"):
        _recorder(tmp_path).write()
    assert sorted(os.listdir(tmp_path)) == ["bench_t.json"]
    assert (tmp_path / "bench_t.json").read_text() == "another run"


def test_overwrite_replaces_at_the_end(tmp_path):
    for name in ("bench_t.json", "bench_t.md"):
        (tmp_path / name).write_text("earlier")
    _recorder(tmp_path, overwrite=True).write()
    assert sorted(os.listdir(tmp_path)) == ["bench_t.json", "bench_t.md"]
    assert _strict_json((tmp_path / "bench_t.json").read_text())["meta"]["tag"] == "t"


def test_a_failed_write_leaves_no_partial_files(tmp_path, monkeypatch):
    for name in ("bench_t.json", "bench_t.md"):
        (tmp_path / name).write_text("earlier")

    def full_disk(*_a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(bench.os, "replace", full_disk)
    with pytest.raises(OSError):
        _recorder(tmp_path, overwrite=True).write()
    assert sorted(os.listdir(tmp_path)) == ["bench_t.json", "bench_t.md"]
    assert (tmp_path / "bench_t.json").read_text() == "earlier"


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_a_failed_run_writes_nothing(error, tmp_path, capsys, monkeypatch):
    """A part that fails (or Ctrl-C) after rows were measured: no file, no folder; Ctrl-C is one line, exit 130."""
    def part(rec, *_a):
        rec.add(kind="throughput", part="d", what="w", variant="default", batch=1, physics_steps_per_s=1.0)
        raise error("stop")

    monkeypatch.setattr(bench, "bench_loop", part)
    argv = ["--out", tmp_path / "out", "--tag", "t", "--duration", "0.1", "--native-batches", "1", "--repeats",
            "1", "--skip", "update", "scaling", "accuracy", "raw", "full", "arm"]
    if error is RuntimeError:
        with pytest.raises(RuntimeError):
            _bench(argv, capsys)
    else:
        rc, _, err = _bench(argv, capsys)
        assert rc == 130 and len(err.strip().splitlines()) == 1 and "interrupted" in err, err
    assert not (tmp_path / "out").exists()


def test_module_entry_point_from_a_checkout(tmp_path):
    """`python -m benchmarks.bench` runs the same command (one refusal line, exit 2)."""
    r = subprocess.run([sys.executable, "-m", "benchmarks.bench", "--out", str(tmp_path), "--repeats", "0"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--repeats" in r.stderr, r.stderr


def test_benchmarks_bench_re_exports_the_set_ups():
    from benchmarks import bench as old

    for name in ("VARIANTS", "_batch_params", "_nominal", "_native_nominal", "_push_cfg", "raw_replay",
                 "add_arguments", "main", "markdown"):
        assert getattr(old, name) is getattr(bench, name), name


def test_bench_runs_and_writes(tmp_path):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    args = p.parse_args(["--out", str(tmp_path), "--tag", "smoke", "--batches", "1", "--native-batches", "1",
                         "--variants", "default", "--duration", "1", "--repeats", "1",
                         "--skip", "update", "scaling", "accuracy", "raw", "full"])
    assert bench.main(args) == 0
    assert sorted(os.listdir(tmp_path)) == ["bench_smoke.json", "bench_smoke.md"]
    data = _strict_json((tmp_path / "bench_smoke.json").read_text())
    parts = {r["part"] for r in data["rows"] if r["kind"] == "throughput"}
    assert {"d", "e", "e+"} <= parts  # the MJX parts compile for 30+ s: test_native covers MJX
    assert all(r["physics_steps_per_s"] > 0 for r in data["rows"] if r["kind"] == "throughput")
    md = (tmp_path / "bench_smoke.md").read_text()
    assert "env-steps/s" in md and "| d |" in md
    assert bench.main(args) == 2  # a second run into the same folder is refused, the files kept
    assert _strict_json((tmp_path / "bench_smoke.json").read_text()) == data
