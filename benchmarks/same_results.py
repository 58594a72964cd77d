"""Behaviour check: the tables of four fixed runs, before and after a change, byte for byte.

    python -m benchmarks.same_results run DIR        # push (native), a small native sweep, toy, modulation
    python -m benchmarks.same_results compare A B    # exit 0 when every table matches

`run` writes DIR/{push,sweep,toy,modulation} with the `saphari-jax` command of the checkout
it runs from. `compare` reads the CSV tables byte for byte and the JSON files without their
timing fields (`TIMING`), the package versions (`SOFTWARE`) and the echo of the config (`CONFIG`: a new config field
with its default changes the echo, not the behaviour), and prints the config keys that
differ for information.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

RUNS = {
    "push": ["push", "--backend", "native", "--rollouts", "20", "--no-progress"],
    "sweep": ["sweep", "--xi-x", "0.01", "0.02", "--seeds", "0", "--rollouts", "20", "--base",
              'backend="native"', "--no-progress", "--no-plots"],
    "toy": ["toy"],
    "modulation": ["modulation"],
}
TABLES = {"push": ["updates.csv", "traces.csv", "metrics.json"], "sweep": ["results.csv", "summary.json"],
          "toy": ["metrics.json"], "modulation": ["metrics.json"]}
TIMING = ("timing_s", "timing", "wall_s_including_compile")
CONFIG = ("config", "sweep")
SOFTWARE = ("software",)  # the package versions a run records


def run(folder: str) -> int:
    for name, argv in RUNS.items():
        out = os.path.join(folder, name)
        cmd = [sys.executable, "-m", "saphari_jax.cli", *argv, "--out", out, "--overwrite"]
        print(" ".join(cmd), flush=True)
        rc = subprocess.call(cmd)
        if rc:
            return rc
    return 0


def _strip(d, drop=TIMING + CONFIG + SOFTWARE):
    if isinstance(d, dict):
        return {k: _strip(v, drop) for k, v in d.items() if k not in drop}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def compare(a: str, b: str) -> int:
    bad = 0
    for name, files in TABLES.items():
        for f in files:
            pa, pb = os.path.join(a, name, f), os.path.join(b, name, f)
            if f.endswith(".json"):
                with open(pa) as fa, open(pb) as fb:
                    ja, jb = json.load(fa), json.load(fb)
                same = _strip(ja) == _strip(jb)
                for key in CONFIG:
                    ca, cb = ja.get(key) or {}, jb.get(key) or {}
                    if isinstance(ca, dict) and isinstance(cb, dict) and ca != cb:
                        keys = sorted(k for k in set(ca) | set(cb) if ca.get(k) != cb.get(k))
                        print(f"      {name}/{f}: the config echo differs in {keys}")
            else:
                with open(pa, "rb") as fa, open(pb, "rb") as fb:
                    same = fa.read() == fb.read()
            print(f"{'same' if same else 'DIFFERENT'}  {name}/{f}")
            bad += not same
    print(f"{bad} of {sum(map(len, TABLES.values()))} tables differ")
    return int(bad > 0)


if __name__ == "__main__":
    verb, *rest = sys.argv[1:] or ["--help"]
    if verb == "run" and len(rest) == 1:
        sys.exit(run(rest[0]))
    if verb == "compare" and len(rest) == 2:
        sys.exit(compare(*rest))
    sys.exit(__doc__)
