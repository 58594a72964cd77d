import os
import sys

import jax

# A first jit(vmap(scan)) on CPU once hung on a futex with async dispatch.
jax.config.update("jax_cpu_enable_async_dispatch", False)
sys.path.insert(0, os.path.dirname(__file__))
