"""`saphari-jax` command line: parses arguments and calls an experiment.

A static table of subcommands: each names a module exposing `add_arguments(parser)` and
`main(args) -> int`; this file only wires them up.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand -> (module under experiments/ with add_arguments(parser) and main(args) -> int, one-line
# help); imported in `main`, so that Ctrl-C during the imports gets one line too
COMMANDS = {
    "toy": ("toy", "C-PI2 on a via-point task without contact (JAX only, seconds)"),
    "push": ("push", "the pushing reproduction of Sec. 2.4 (learning curve, Figs. 3-4)"),
    "modulation": ("modulation", "DS modulation and the optimal modulated velocity (Fig. 1)"),
    "sweep": ("sweep", "sweeps of the exploration noise, cost weights and more: many learners side by side, "
                     "spread over every device"),
    "render": ("render", "render push.mp4 from a finished push run's checkpoint, without learning again"),
    "bench": ("bench", "speed benchmarks of the physics (MJX and MuJoCo in C) and of C-PI2 updates -> JSON + Markdown"),
}


def compilation_cache_dir() -> str | None:
    """Where compiled programs persist between runs (None: off).

    On by default in the user cache folder ($XDG_CACHE_HOME or ~/.cache, then
    saphari_jax/jax); SAPHARI_JAX_CACHE_DIR moves it, SAPHARI_JAX_CACHE=0 turns it off, and
    JAX's own JAX_COMPILATION_CACHE_DIR, where set, wins.
    """
    if os.environ.get("SAPHARI_JAX_CACHE", "1").lower() in ("0", "off", "false", "no"):
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.environ.get("SAPHARI_JAX_CACHE_DIR") or os.path.join(base, "saphari_jax", "jax")


def _enable_compilation_cache() -> None:
    path = compilation_cache_dir()
    if path is None:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    # every program, the many small ones of eager set-up code too: each costs tens of ms to compile
    # and a few to load, so keeping them shortens a warm start by seconds
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


class ArgumentParser(argparse.ArgumentParser):
    """argparse with its errors (a bad flag, a value of the wrong type) as one line on stderr, exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the flags)\n")


EXAMPLES = """examples:
  saphari-jax push                  the pushing reproduction (Figs. 3-4) into results/push
  saphari-jax push --rollouts 20 --seeds 0 1 --out results/try
                                    a quick try of it (about half a minute)
  saphari-jax modulation            Fig. 1 into results/modulation
  saphari-jax sweep --xi-x 0.01 0.02 0.04
                                    three noise levels side by side
  saphari-jax render results/push   the video of a finished push run
  saphari-jax push --help           the flags of one command, with examples
"""


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # outside a command's own handling (imports, parsing, start-up)
        print("saphari-jax: interrupted", file=sys.stderr)
        return 130


def _main(argv) -> int:
    mods = {name: importlib.import_module(f"experiments.{mod}") for name, (mod, _) in COMMANDS.items()}
    parser = ArgumentParser(prog="saphari-jax", description="C-PI2 and DS modulation of SAPHARI D6.2.1 in JAX "
                            "and MuJoCo: pick a command", epilog=EXAMPLES,
                            formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (_, help_) in COMMANDS.items():
        mods[name].add_arguments(sub.add_parser(name, help=help_, description=help_, allow_abbrev=False))
    args = parser.parse_args(argv)
    _enable_compilation_cache()
    return int(mods[args.command].main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
