"""`saphari-jax` command line: parses arguments and calls an experiment.

Each experiment module under `experiments/` exposes `add_arguments(parser)` and
`main(args) -> int`; this file only wires them up.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module, one-line help)
COMMANDS = {
    "toy": ("experiments.toy", "C-PI2 on the contact-free via-point task (pure JAX, seconds)"),
    "push": ("experiments.push", "the pushing reproduction of Sec. 2.4 (learning curve, Figs. 3-4)"),
    "modulation": ("experiments.modulation", "DS modulation and the optimal modulated velocity (Fig. 1)"),
    "sweep": ("experiments.sweep", "sweeps of exploration noise etc.: whole learners side by side, sharded"),
    "bench": ("benchmarks.bench", "throughput benchmarks (MJX, native MuJoCo, C-PI2 updates) -> JSON + Markdown"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="saphari-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (modname, help_) in COMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:  # an experiment not built yet must not break the others
            if e.name is None or not modname.startswith(e.name):  # the module or a parent package
                raise
            continue
        modules[name] = mod
        p = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(p)
    args = parser.parse_args(argv)
    return int(modules[args.command].main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
