"""`python -m benchmarks.bench`: `saphari-jax bench` from a checkout; the code is `experiments.bench`.

    python -m benchmarks.bench --tag gpu --batches 4096 32768 131072

The other benchmark scripts import its set-ups from here.
"""

import sys

from experiments.bench import *  # noqa: F401,F403
from experiments.bench import VARIANTS, _batch_params, _native_nominal, _nominal, _push_cfg, raw_replay  # noqa: F401

if __name__ == "__main__":
    from saphari_jax.cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))
