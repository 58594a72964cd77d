"""The start of the `saphari-jax` command line, before its modules have loaded.

While the command line imports its modules (JAX's import takes seconds), Ctrl-C ends it at
once with one line and exit code 130. A KeyboardInterrupt raised inside an import can land
in a callback of JAX's that swallows it, so that the command would go on as if nothing had
happened; a signal handler that exits cannot be swallowed. Nothing is written or held yet,
so there is nothing to clean up. Once the modules are loaded, Python's own
KeyboardInterrupt is back, and each command turns it into its own line.
"""

from __future__ import annotations

import os
import signal
import sys
import threading


def command_line_starting() -> bool:
    """This process runs the command line: its script `saphari-jax`, or `python -m saphari_jax.cli`
    (not a program that imports the package)."""
    argv = list(getattr(sys, "orig_argv", ()))
    as_module = any(a == "saphari_jax.cli" and argv[i - 1] == "-m" for i, a in enumerate(argv) if i)
    return as_module or os.path.basename(sys.argv[0] if sys.argv else "") == "saphari-jax"


def _exit_interrupted(*_) -> None:
    sys.stderr.write("saphari-jax: interrupted\n")
    sys.stderr.flush()
    os._exit(130)


def exit_interrupted_while_starting(on: bool) -> None:
    """Ctrl-C exits at once (`on`), or raises KeyboardInterrupt again; the main thread only."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _exit_interrupted if on else signal.default_int_handler)
