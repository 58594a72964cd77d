"""Smoke test: the benchmark runs at a tiny batch and writes its JSON and Markdown (no timings asserted).

The MJX parts are skipped here (their compile alone takes 30-40 s on 2 cores); the same
engine calls are exercised by tests/test_native.py.
"""

import argparse
import json

from benchmarks import bench


def test_bench_runs_and_writes(tmp_path):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    args = p.parse_args(["--out", str(tmp_path), "--tag", "smoke", "--batches", "1", "--native-batches", "1",
                         "--variants", "default", "--duration", "1", "--repeats", "1",
                         "--skip", "update", "scaling", "accuracy", "raw", "full"])
    assert bench.main(args) == 0
    data = json.loads((tmp_path / "bench_smoke.json").read_text())
    parts = {r["part"] for r in data["rows"] if r["kind"] == "throughput"}
    assert {"d", "e", "e+"} <= parts  # the MJX parts compile for 30+ s: test_native covers MJX
    assert all(r["physics_steps_per_s"] > 0 for r in data["rows"] if r["kind"] == "throughput")
    md = (tmp_path / "bench_smoke.md").read_text()
    assert "env-steps/s" in md and "| d |" in md
