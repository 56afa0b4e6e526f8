"""The simulator core's import graph: arrows point one way, and every import is visible.

Each module of ``carshare_env.core`` imports the package's modules at its top only (no
import inside a function, none under ``TYPE_CHECKING``), the graph has no cycle, and it is
the one pinned here: a new arrow is a design decision, made by editing :data:`ALLOWED`.
"""

from __future__ import annotations

import ast
from pathlib import Path

import carshare_env.core

CORE = Path(carshare_env.core.__file__).parent
PKG = "carshare_env."

#: module -> the package modules it imports (``config`` is the package's config module)
ALLOWED: dict[str, set[str]] = {
    "backends": {"config", "core.micro", "core.network", "core.traffic"},
    "demand": {"config", "core.network"},
    "disruptions": {"config", "core.network"},
    "fleet": set(),
    "graphml": {"core.network"},
    "jit": {"core.numba_cache"},
    "kernels": {
        "core.fleet",
        "core.jit",
        "core.metrics",
        "core.routing_kernels",
        "core.traffic_kernels",
        "core.twin_kernels",
    },
    "limits": {"config", "core.network"},
    "maps": {"config", "core.graphml", "core.network"},
    "metrics": {"core.jit"},
    "micro": {"config", "core.network", "core.traffic", "core.travel_time"},
    "micro_road": {"core.network"},
    "network": {"config"},
    "numba_cache": set(),
    "planner": {"core.fleet", "core.network", "core.routing", "core.routing_kernels", "core.twin"},
    "requests": {"config", "core.demand", "core.network"},
    "routing": {"core.jit", "core.network", "core.routing_kernels", "core.traffic"},
    "routing_kernels": {"core.fleet", "core.jit", "core.travel_time"},
    "service": {"config", "core.fleet", "core.requests"},
    "simulator": {
        "config",
        "core.backends",
        "core.demand",
        "core.disruptions",
        "core.fleet",
        "core.kernels",
        "core.limits",
        "core.maps",
        "core.metrics",
        "core.network",
        "core.planner",
        "core.routing",
        "core.routing_kernels",
        "core.service",
        "core.snapshot",
        "core.traffic",
        "core.twin",
    },
    "snapshot": {"config", "core.network", "core.snapshot_schema"},
    "snapshot_schema": set(),
    "traffic": {"config", "core.jit", "core.network", "core.traffic_kernels", "core.travel_time"},
    "traffic_kernels": {"core.jit", "core.travel_time"},
    "travel_time": {"core.jit"},
    "twin": {
        "config",
        "core.jit",
        "core.metrics",
        "core.network",
        "core.travel_time",
        "core.twin_kernels",
    },
    "twin_kernels": {"core.jit"},
}
#: imports made late on purpose, by ``importlib``: an optional extra's module
LAZY: dict[str, set[str]] = {"micro": {"core.micro_road"}}


def _package_names(node: ast.AST) -> set[str]:
    """The package modules an import statement names (``from carshare_env.core import x``
    names ``core.x``)."""
    if isinstance(node, ast.Import):
        return {a.name[len(PKG) :] for a in node.names if a.name.startswith(PKG)}
    if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(PKG):
        mod = node.module[len(PKG) :]
        subs = {f"{mod}.{a.name}" for a in node.names}
        known = {f"core.{p.stem}" for p in CORE.glob("*.py")}
        return {s for s in subs if s in known} or {mod}
    return set()


def _scan(path: Path) -> tuple[set[str], list[str], set[str]]:
    """(top-level package imports, misplaced ones as 'line: what', importlib targets)."""
    tree = ast.parse(path.read_text(), str(path))
    top: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Try):  # an optional dependency's import at module level
            for sub in node.body:
                top |= _package_names(sub)
        top |= _package_names(node)
    bad, lazy = [], set()
    top_nodes = set(map(id, tree.body))
    for node in ast.walk(tree):
        names = _package_names(node)
        if names and id(node) not in top_nodes:
            bad.append(f"{path.name}:{node.lineno}: {sorted(names)}")
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and str(node.args[0].value).startswith(PKG)
        ):
            lazy.add(str(node.args[0].value)[len(PKG) :])
    return top, bad, lazy


def _graph() -> dict[str, set[str]]:
    out = {}
    for path in sorted(CORE.glob("*.py")):
        if path.stem != "__init__":
            out[path.stem] = _scan(path)[0]
    return out


def test_core_imports_only_at_module_level():
    bad = []
    for path in sorted(CORE.glob("*.py")):
        _, misplaced, lazy = _scan(path)
        bad += misplaced
        bad += [f"{path.name}: importlib {m}" for m in lazy - LAZY.get(path.stem, set())]
    assert not bad, "imports of package modules inside functions or TYPE_CHECKING:\n" + "\n".join(
        bad
    )


def test_core_import_graph_is_the_pinned_one():
    got = _graph()
    assert set(got) == set(ALLOWED), "a core module was added or removed: pin its imports"
    diff = {m: (sorted(got[m] - ALLOWED[m]), sorted(ALLOWED[m] - got[m])) for m in got}
    diff = {m: d for m, d in diff.items() if d != ([], [])}
    assert not diff, f"core import graph changed (module: (new arrows, gone arrows)): {diff}"


def test_core_import_graph_has_no_cycle():
    graph = {
        m: {d[len("core.") :] for d in deps if d.startswith("core.")}
        for m, deps in _graph().items()
    }
    for m, deps in LAZY.items():
        graph[m] |= {d[len("core.") :] for d in deps}
    done: set[str] = set()

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, f"import cycle: {' -> '.join(path + (m,))}"
        if m in done:
            return
        for d in sorted(graph[m]):
            visit(d, path + (m,))
        done.add(m)

    for m in sorted(graph):
        visit(m, ())


def test_core_imports_no_rl_library():
    rl = ("gymnasium", "pettingzoo", "torch", "stable_baselines3", "ray")
    for path in sorted(CORE.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            assert not any(m.split(".")[0] in rl for m in mods), f"{path.name} imports {mods}"


def test_no_private_reach_ins_in_core_and_envs():
    """``obj._name`` only on ``self``: what another object needs is its owner's public API."""
    found = []
    for folder in (CORE, CORE.parent / "envs"):
        for path in sorted(folder.glob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if (
                    isinstance(node, ast.Attribute)
                    and node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                ):
                    found.append(f"{folder.name}/{path.name}:{node.lineno}: {ast.unparse(node)}")
    assert not found, "private attributes read across objects:\n" + "\n".join(found)
