"""What JAX compiles inside a `with compiles() as c:` block, seen through JAX's public hooks.

The "Compiling ..." records that `jax.log_compiles()` writes to the "jax" logger, and the
'/jax/core/compile/backend_compile_duration' event of `jax.monitoring`.
"""

import contextlib
import logging

import jax

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"


class _Compiles(logging.Handler):
    """Collects the "Compiling ..." log records and backend compile events of a window."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.logged, self.backend = [], 0

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling"):
            self.logged.append(msg[:120])

    def on_event(self, event, duration_secs, **kwargs):
        del duration_secs, kwargs
        self.backend += event == BACKEND_COMPILE


@contextlib.contextmanager
def compiles():
    """Yields a `_Compiles` filled with what JAX compiles inside the `with` block."""
    rec, log = _Compiles(), logging.getLogger("jax")
    log.addHandler(rec)
    jax.monitoring.register_event_duration_secs_listener(rec.on_event)
    try:
        with jax.log_compiles(True):
            yield rec
    finally:
        jax.monitoring.unregister_event_duration_listener(rec.on_event)
        log.removeHandler(rec)
