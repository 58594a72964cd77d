"""The API reference: pdoc builds it from the docstrings without a warning, for every module."""

from __future__ import annotations

import inspect
import os
import pkgutil
import subprocess
import sys

import pytest

import saphari_jax

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    """Runs `python -m pdoc saphari_jax -o <tmp>` once; returns (output folder, log lines)."""
    pytest.importorskip("pdoc")
    out = tmp_path_factory.mktemp("api")
    # no OpenGL: importing mujoco would otherwise probe GLFW through a subprocess, which pdoc
    # suppresses during imports (and warns about)
    env = {**os.environ, "MUJOCO_GL": "disable"}
    r = subprocess.run([sys.executable, "-W", "default", "-m", "pdoc", "saphari_jax", "-o", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    log = (r.stdout + r.stderr).splitlines()
    assert r.returncode == 0, "\n".join(log[-40:])
    return out, log


def test_api_reference_builds_without_warnings(api):
    _, log = api
    warnings = [ln for ln in log if ln.lstrip().lower().startswith(("warn", "warning")) or "Warning:" in ln]
    shown = "\n".join(w[:300] for w in warnings[:12])
    more = f"\n... and {len(warnings) - 12} more" if len(warnings) > 12 else ""
    assert not warnings, f"pdoc reported {len(warnings)} warning(s):\n{shown}{more}"


def test_api_reference_covers_every_module(api):
    out, _ = api
    pages = {p.relative_to(out).as_posix() for p in out.rglob("*.html")}
    # every non-private module except the CLI entry point (a command, not an API)
    modules = [m.name for m in pkgutil.walk_packages(saphari_jax.__path__, "saphari_jax.")
               if not m.name.rsplit(".", 1)[-1].startswith("_") and m.name != "saphari_jax.cli"]
    missing = [m for m in modules if m.replace(".", "/") + ".html" not in pages]
    assert "saphari_jax.html" in pages
    assert not missing, f"modules without an API page: {missing}"


def _has_own_doc(name, obj):
    doc = inspect.getdoc(obj) or ""
    # a NamedTuple without a docstring gets the generated "Name(field, ...)"
    return bool(doc.strip()) and not doc.startswith(f"{name}(")


def test_every_public_name_has_a_docstring():
    missing = [n for n in saphari_jax.__all__
               if (inspect.isfunction(getattr(saphari_jax, n)) or inspect.isclass(getattr(saphari_jax, n)))
               and not _has_own_doc(n, getattr(saphari_jax, n))]
    assert not missing, f"public names without a docstring: {missing}"
