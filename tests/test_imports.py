"""The package's layers: no import cycles, pure maths, and a light `import saphari_jax`."""

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "saphari_jax"
MATHS = ("basis", "cdmp", "noise", "cpi2", "costs", "modulation", "demos", "types")
NOT_IN_MATHS = ("saphari_jax.engine", "saphari_jax.envs", "saphari_jax.cli", "experiments", "benchmarks", "mujoco",
                "matplotlib", "tqdm", "json", "csv", "os", "pathlib")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module a file imports (at any depth of the file), as dotted names."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    return {m: {i for i in _imports(p) if i in files and i != m} for m, p in files.items()}


def test_no_import_cycles():
    graph = _graph()
    graph.pop("saphari_jax", None)  # the package re-exports its modules; they never import it
    state, cycles = {}, []

    def visit(m, path):
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                cycles.append(path + [n])
            elif n not in state:
                visit(n, path + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_maths_imports_no_engine_env_or_io():
    for name in MATHS:
        bad = [i for i in _imports(PKG / f"{name}.py") if i.startswith(NOT_IN_MATHS)]
        assert not bad, (name, bad)


def test_import_is_light():
    code = ("import sys, saphari_jax; bad = [m for m in ('mujoco', 'mujoco.rollout', 'mujoco.mjx') "
            "if m in sys.modules]; print(bad); assert not bad; assert saphari_jax.cpi2_module.__name__ == "
            "'saphari_jax.cpi2'; assert saphari_jax.engine.native.__name__ == 'saphari_jax.engine.native'; "
            "assert saphari_jax.engine.rollout.__name__ == 'saphari_jax.engine.rollout'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_envs_take_the_shared_types_from_types():
    """The envs import Action, Cost, Env, ... from `saphari_jax.types`, where they live, not from the engine."""
    import saphari_jax.types as types

    shared = {n for n, v in vars(types).items() if isinstance(v, type) and v.__module__ == types.__name__}
    bad = []
    for path in (PKG / "envs").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("saphari_jax.engine"):
                bad += [f"{path.relative_to(PKG)}: {a.name}" for a in node.names if a.name in shared]
    assert not bad, bad


def test_installed_packages_leave_out_benchmarks():
    """pyproject's package list (as setuptools finds it) holds saphari_jax and experiments, no
    top-level `benchmarks`; neither the package nor the experiments import it."""
    import tomllib

    from setuptools import find_namespace_packages

    root = PKG.parent
    find = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    found = find_namespace_packages(where=str(root), include=find["include"], exclude=find.get("exclude", ()))
    tops = {p.split(".")[0] for p in found}
    assert tops == {"saphari_jax", "experiments"}, sorted(tops)
    uses = [f"{p.relative_to(root)}: {i}" for p in [*PKG.rglob("*.py"), *(root / "experiments").rglob("*.py")]
            for i in _imports(p) if i == "benchmarks" or i.startswith("benchmarks.")]
    assert not uses, uses


def test_the_push_run_imports_its_setup_never_the_reverse():
    """The arrows point one way: experiments.push imports the task's setup (pushing_task), its report and
    its videos; none of these imports experiments.push back, and the setup imports neither of the others."""
    root = Path(__file__).resolve().parents[1] / "experiments"

    def imported(name):
        tree = ast.parse((root / f"{name}.py").read_text())
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        return out

    for name in ("pushing_task", "render", "report", "sweep_report"):
        assert "experiments.push" not in imported(name), name
    task = imported("pushing_task")
    assert not {"experiments.render", "experiments.report"} & task, task
    assert "experiments.pushing_task" in imported("push")
