import os
import sys

import jax

# A first jit(vmap(scan)) on CPU once hung on a futex with async dispatch.
jax.config.update("jax_cpu_enable_async_dispatch", False)
sys.path.insert(0, os.path.dirname(__file__))


def pytest_collection_modifyitems(config, items):
    """The default reproduction first: it is the longest test, so the workers of a parallel
    run (`-n 2`) finish together."""
    items.sort(key=lambda item: not item.nodeid.startswith("tests/test_push_learning.py"))
