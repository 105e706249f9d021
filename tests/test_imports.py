"""The package's import graph, parsed from the source (no import executed): no cycles, no module taking another
module's private (``_name``) object, and imports inside function bodies only for optional dependencies; and, in
fresh interpreters, what importing the package and the CLI's fast paths load."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import mcdesign

ROOT = Path(mcdesign.__file__).resolve().parent
OPTIONAL = ("matplotlib", "mujoco", "jax.experimental.pallas", "ipywidgets")
DEFERRED = ("mcdesign.cli", "mcdesign.jax_settings", "mcdesign.logs")


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        out[name] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path):
    """``(target module, imported name or None, inside a function?)`` for every import of ``name``."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            for sub in ast.walk(node):
                if sub is not node:
                    in_function.add(id(sub))
    for node in ast.walk(tree):
        inside = id(node) in in_function
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                yield (full if full in MODULES else base), (None if full in MODULES else a.name), inside, base
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, inside, a.name


def _graph():
    graph = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for target, _, _, _ in _imports(m, p):
            if target in MODULES and target != m:
                graph[m].add(target)
    return graph


def test_no_import_cycles():
    graph = _graph()
    state, cycles = {}, []

    def visit(v, stack):
        state[v] = 1
        stack.append(v)
        for w in graph[v]:
            if state.get(w) == 1:
                cycles.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w, stack)
        stack.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_private_names_across_modules():
    bad = [f"{m} imports {n} from {t}" for m, p in MODULES.items() for t, n, _, _ in _imports(m, p)
           if n and n.startswith("_") and not n.startswith("__") and t in MODULES and t != m]
    assert not bad, bad


def test_imports_inside_functions_are_optional_dependencies_only():
    """Except in DEFERRED: the CLI, whose ``--version`` and ``--help`` must not load JAX, the JAX settings,
    which import the JAX-using cache module once JAX is imported, and the progress bars, which choose tqdm's text or
    notebook bar when the first bar is made (importing tqdm's notebook support warns where ipywidgets is absent)."""
    bad = [f"{m}: {base} {n or ''}" for m, p in MODULES.items() for _, n, inside, base in _imports(m, p)
           if inside and m not in DEFERRED and not (base.startswith(OPTIONAL) or f"{base}.{n}".startswith(OPTIONAL))]
    assert not bad, bad


def test_the_graph_is_not_empty():
    """The parser sees the package (a guard against the tests above passing on nothing)."""
    graph = _graph()
    assert len(MODULES) > 20 and sum(map(len, graph.values())) > 40
    assert "mcdesign.engine" in graph["mcdesign.monospinner.loop"]


def test_import_and_config_validation_start_no_jax_backend():
    """``jax.distributed.initialize`` must run before any backend starts, so neither importing the package nor
    validating any shipped config may start one (checked in a fresh interpreter)."""
    import subprocess
    import sys

    code = (
        "import jax._src.xla_bridge as xb\n"
        "def trap(*a, **k):\n"
        "    raise SystemExit('a JAX backend was started')\n"
        "xb.backends = trap\n"
        "import mcdesign\n"
        "for name in mcdesign.example_configs():\n"
        "    mcdesign.load_config(mcdesign.example_config(name))\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def _fresh(code: str, env: dict | None = None) -> str:
    """stdout of ``code`` run in a fresh interpreter (the suite's environment, or ``env``)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.strip()


@pytest.mark.parametrize("flag", ["--version", "--help"])
def test_version_and_help_do_not_import_jax(flag):
    """``mcdesign --version`` (and ``--help``) answer without importing JAX, the models or pydantic: the modules
    loaded by the time the CLI's ``main`` exits, looked up in ``sys.modules`` (the command's ``entry`` then
    leaves through ``os._exit``)."""
    code = (
        "import sys\n"
        "from mcdesign.cli import main\n"
        "try:\n"
        f"    main([{flag!r}])\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        "heavy = ('jax', 'jaxlib', 'pydantic', 'xarray', 'mcdesign.api', 'mcdesign.registry')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = _fresh(code).splitlines()
    if flag == "--version":
        assert out[0] == f"mcdesign {mcdesign.__version__}"
    assert out[-1] == "[]", out


def test_jax_runs_in_float64_whoever_imports_it_first(tmp_path):
    """``import mcdesign`` defers JAX, yet float64 mode and the compilation cache hold from JAX's first import on,
    here the user's own ``import jax`` after a mere ``find_spec`` probe (a model module importing JAX takes the
    same path; JAX imported before mcdesign is the order of the suite's conftest). The API names load on first
    use."""
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = _fresh("import importlib.util, sys, mcdesign; assert 'jax' not in sys.modules; "
                 "importlib.util.find_spec('jax'); import jax; "
                 "print(jax.numpy.ones(1).dtype, jax.config.jax_compilation_cache_dir); "
                 "print(mcdesign.sweep.__module__, mcdesign.ConfigError.__module__, "
                 "mcdesign.sweeps.run_sweep.__name__)",
                 env)
    assert out.splitlines() == [f"float64 {tmp_path / 'mcdesign' / 'jax'}", "mcdesign.api mcdesign.config run_sweep"]


MODEL_PACKAGES = ("mcdesign.monospinner", "mcdesign.quadrotor", "mcdesign.hexarotor", "mcdesign.multicopter")


def test_the_core_never_imports_a_model_package():
    """Data flows from the core to the models and never back: only the registry names the models."""
    core = [m for m in MODULES if not m.startswith(MODEL_PACKAGES) and m != "mcdesign.registry"]
    bad = [f"{m} imports {t}" for m in core for t, _, _, base in _imports(m, MODULES[m])
           if t.startswith(MODEL_PACKAGES) or base.startswith(MODEL_PACKAGES)]
    assert len(core) > 15 and not bad, bad
