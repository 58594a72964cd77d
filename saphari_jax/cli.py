"""`saphari-jax` command line: parses arguments and calls an experiment.

A static table of subcommands: each names a module exposing `add_arguments(parser)` and
`main(args) -> int`; this file only wires them up.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

from saphari_jax._start import command_line_starting, exit_interrupted_while_starting
from saphari_jax.config import refuse_repeats, strip_given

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


# what mujoco accepts in MUJOCO_GL when it is first imported (it raises on anything else), by system
MUJOCO_GL_VALUES = {"Linux": ("egl", "osmesa", "glfw", "glx"), "Darwin": ("glfw", "cgl"), "Windows": ("glfw", "wgl")}
MUJOCO_GL_OFF = ("disable", "disabled", "off", "false", "0", "enable", "enabled", "on", "true", "1", "")
EXIT_REFUSED = 2  # as a refused flag (argparse's own code)


def mujoco_gl_error() -> str | None:
    """The refusal of a MUJOCO_GL mujoco would refuse at import (one line), or None."""
    import platform

    v = os.environ.get("MUJOCO_GL")
    if v is None:
        return None
    backends = MUJOCO_GL_VALUES.get(platform.system(), ("glfw",))
    if v.lower().strip() in backends + MUJOCO_GL_OFF:
        return None
    return (f"MUJOCO_GL = {v!r} is out of range; allowed: {', '.join(backends)} or disable (the OpenGL backend "
            "MuJoCo renders with), or unset it")


def cache_error() -> str | None:
    """The refusal of a compilation cache folder that a variable names and that cannot be one, or None."""
    path = compilation_cache_dir()
    if path is None:
        return None
    var = next((k for k in ("JAX_COMPILATION_CACHE_DIR", "SAPHARI_JAX_CACHE_DIR", "XDG_CACHE_HOME")
                if os.environ.get(k)), None)
    if var is None:  # the default folder under the home folder: a run goes on without a cache there
        return None
    where = f"{var} = {os.environ[var]!r}"
    probe = os.path.abspath(path)
    real = os.path.realpath(probe)
    if any(real == top or real.startswith(top + "/") for top in ("/proc", "/sys", "/dev")):
        return f"{where}: the compilation cache folder {path!r} lies on a kernel file system; allowed: a folder on a disk"
    if os.path.lexists(probe) and not os.path.isdir(probe):
        return f"{where}: the compilation cache folder {path!r} exists and is not a folder; allowed: a folder"
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe) or not os.access(probe, os.W_OK | os.X_OK):
        return (f"{where}: the compilation cache folder {path!r} cannot be written ({probe!r} is not a writable "
                "folder); allowed: a writable folder, or SAPHARI_JAX_CACHE=0 for no cache")
    return None


def platform_error(args) -> str | None:
    """The refusal of a JAX_PLATFORMS that JAX cannot start on this machine (one line), or None.

    JAX starts its platforms here, once the flags are read: a multi-host sweep starts them
    only after `jax.distributed.initialize`, so it is left to JAX's own message.
    """
    v = os.environ.get("JAX_PLATFORMS")
    if not v or getattr(args, "distributed", False):
        return None
    import jax

    try:
        jax.devices()
    except (RuntimeError, AssertionError) as e:  # an unknown name, or a known one this machine lacks
        why = " ".join(str(e).split()) or "no device of it"
        return (f"JAX_PLATFORMS = {v!r}: JAX cannot start it on this machine ({why[:200]}); allowed: a platform "
                "this machine has (cpu everywhere), or unset it")
    return None


def empty_config_error(args) -> str | None:
    """--config '' names no file (an unset shell variable, often): refused rather than read as no file."""
    if getattr(args, "config", None) == "":
        return "--config '' is out of range; allowed: the name of a JSON file"
    return None


def _refuse(line: str, command: str | None = None) -> int:
    print(f"saphari-jax{' ' + command if command else ''}: error: {line}", file=sys.stderr)
    return EXIT_REFUSED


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

    def parse_known_args(self, args=None, namespace=None):
        ns, rest = super().parse_known_args(args, namespace)
        return strip_given(ns), rest


EXAMPLES = """examples:
  saphari-jax push                  the pushing reproduction (Figs. 3-4) into results/push
  saphari-jax push --rollouts 20 --seeds 0 1 --out results/try_push
                                    a quick try of it (about half a minute)
  saphari-jax modulation            Fig. 1 into results/modulation
  saphari-jax sweep --xi-x 0.01 0.02 0.04
                                    three noise levels side by side
  saphari-jax render results/push --seed 1
                                    the video of another random seed of a finished
                                    push run (push.mp4 shows the first)
  saphari-jax push --help           the flags of one command, with examples
"""


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # outside a command's own handling (imports, parsing, start-up)
        print("saphari-jax: interrupted", file=sys.stderr)
        return 130


def _main(argv) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    gl = mujoco_gl_error()
    if gl is not None and not any(a in ("-h", "--help") for a in argv):
        return _refuse(gl)
    starting = command_line_starting()
    with _mujoco_gl_off() if gl is not None else contextlib.nullcontext():  # --help needs no OpenGL
        if starting:
            exit_interrupted_while_starting(True)
        try:
            mods = {name: importlib.import_module(f"experiments.{mod}") for name, (mod, _) in COMMANDS.items()}
        finally:
            if starting:
                exit_interrupted_while_starting(False)
        parser = ArgumentParser(prog="saphari-jax", description="C-PI2 and DS modulation of SAPHARI D6.2.1 in JAX "
                                "and MuJoCo: pick a command", epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
        sub = parser.add_subparsers(dest="command", required=True)
        for name, (_, help_) in COMMANDS.items():
            mods[name].add_arguments(sub.add_parser(name, help=help_, description=help_, allow_abbrev=False))
        refuse_repeats(parser)  # every flag at most once
        args = parser.parse_args(argv)
    for error in (lambda: gl, lambda: empty_config_error(args), cache_error, lambda: platform_error(args)):
        line = error()
        if line is not None:
            return _refuse(line, args.command)
    _enable_compilation_cache()
    return int(mods[args.command].main(args) or 0)


@contextlib.contextmanager
def _mujoco_gl_off():
    """MUJOCO_GL=disable while mujoco is imported (it refuses an unknown value), then as it was."""
    old = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        yield
    finally:
        os.environ["MUJOCO_GL"] = old


if __name__ == "__main__":
    sys.exit(main())
