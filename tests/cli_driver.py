"""Runs `saphari-jax` command lines one after another in one Python process.

    python tests/cli_driver.py JOBS.json RESULTS.json

JOBS.json maps a name to an argv (after `saphari-jax`). Each runs as
`saphari_jax.cli.main(argv)` with its own stdout and stderr; its exit code is main's return
value or its `SystemExit` code, and an exception that escapes is written to its stderr as
the traceback a user would see (exit 1). One start and one import of JAX serve every
command line, so `tests/test_inputs.py` checks dozens of refusals in seconds; the few it
runs as separate processes cover what a fresh start prints. A results folder a command
line still holds when it returns (`experiments.inputs.hold_folder`) is a leak: it is named
on that command line's stderr and released, so the next one starts clean.
"""

import contextlib
import io
import json
import sys
import traceback


def run_one(main, argv) -> dict:
    from experiments import inputs

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            if not isinstance(e.code, (int, type(None))):
                print(e.code, file=sys.stderr)
        except BaseException:  # noqa: BLE001 (what the user would see)
            traceback.print_exc()
            rc = 1
        leaked = sorted(inputs._HELD)
        if leaked:
            print(f"cli_driver: folders still held after the command line: {leaked}", file=sys.stderr)
            inputs._release_all()
    return {"returncode": int(rc or 0), "stdout": out.getvalue(), "stderr": err.getvalue()}


def main(jobs_path: str, results_path: str) -> int:
    import jax

    from saphari_jax import cli

    with open(jobs_path) as f:
        jobs = json.load(f)
    keep = ("jax_enable_x64", "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    saved = {k: getattr(jax.config, k) for k in keep}
    results = {}
    for name, argv in jobs.items():
        results[name] = run_one(cli.main, argv)
        for k, v in saved.items():  # each command line starts from the same JAX settings
            jax.config.update(k, v)
    with open(results_path, "w") as f:
        json.dump(results, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
