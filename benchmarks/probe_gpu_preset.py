"""Probe: which MJX float32 solver settings keep the pusher's physics within `push.BOX_TOL`.

Runs `experiments.push.physics_check` (the check a GPU run makes before learning) for each
candidate of `CANDIDATES` on this machine: the noise-free initial policies of the first
four seeds of the default config run 10 s in MJX with the candidate's physics, and on
MuJoCo C float64 with the default solver (4 iterations, 8 line-search iterations,
elliptic cones); the box's largest final distance between the two is reported. XLA on a
CPU computes the same float32 arithmetic as on a GPU up to the order of reductions, so this
chooses the preset's solver settings without a GPU; a GPU run repeats the check itself.

    python -m benchmarks.probe_gpu_preset [--only NAME ...]   # writes benchmarks/results/probe_gpu_preset.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "probe_gpu_preset.json"
CANDIDATES = {  # name -> PushingConfig overrides (all float32)
    "4/8 elliptic (default solver)": {},
    "4/4 elliptic": {"iterations": 4, "ls_iterations": 4},
    "2/4 elliptic": {"iterations": 2, "ls_iterations": 4},
    "4/8 pyramidal": {"cone": "pyramidal"},
    "4/4 pyramidal": {"iterations": 4, "ls_iterations": 4, "cone": "pyramidal"},
    "2/2 pyramidal": {"iterations": 2, "ls_iterations": 2, "cone": "pyramidal"},
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", choices=sorted(CANDIDATES), default=None)
    p.add_argument("--out", default=str(OUT))
    a = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # the float64 reference; the candidates set float32 themselves
    import mujoco

    from experiments import push

    rows = []
    for name in a.only or CANDIDATES:
        physics = {"precision": "float32", **CANDIDATES[name]}
        cfg = dataclasses.replace(push.PushConfig(backend="mjx"), physics=physics, gpu_preset=False)
        t = time.perf_counter()
        check = push.physics_check(cfg)
        rows.append({"candidate": name, "physics": physics, "box_diff_max_m": check["box_diff_max_m"],
                     "tolerance_m": check["tolerance_m"], "pass": check["pass"],
                     "seconds": round(time.perf_counter() - t, 1)})
        print(json.dumps(rows[-1]), flush=True)
    doc = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": f"{platform.machine()}, {jax.devices()[0].platform}",
           "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__},
           "command": "python -m benchmarks.probe_gpu_preset", "preset": push.GPU_PRESET,
           "seeds": list(check["seeds"]), "rows": rows}
    from experiments.report import write_json

    write_json(a.out, doc)
    print(f"Wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
