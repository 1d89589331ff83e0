"""The package's import graph: no cycles, module-level or in-function; inference does not
import training.

The graph has an edge ``a -> b`` for every import of ``b`` in ``a``: at module level, inside
functions and methods, and to every package ``b`` passes through (importing ``x.y.z`` runs
``x/y/__init__.py`` first). Two kinds of import are left out: those under ``if TYPE_CHECKING:``
(never executed) and those under ``if __name__ == "__main__":`` (executed only when the file
runs as a script, as the module ``__main__``, which nothing imports).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "crowdrl"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _skipped(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` / ``if typing.TYPE_CHECKING:`` / ``if __name__ == "__main__":``."""
    src = ast.unparse(test).replace("'", '"')
    return src in ("TYPE_CHECKING", "typing.TYPE_CHECKING", '__name__ == "__main__"')


def _imports(path: Path, name: str, modules: set[str], *, in_functions: bool) -> set[str]:
    """crowdrl modules (and the packages on their way) that ``name`` imports: statements at
    module level, and with ``in_functions`` those inside functions too."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()

    def add(target: str) -> None:
        parts = target.split(".")
        for i in range(2, len(parts) + 1):  # the packages on the way, then the module
            mod = ".".join(parts[:i])
            if mod in modules and not name.startswith(mod + "."):  # own parents: already run
                out.add(mod)

    def visit(nodes) -> None:
        for node in nodes:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                if in_functions:
                    visit(node.body if isinstance(node.body, list) else [])
                continue
            if isinstance(node, ast.Import):
                for a in node.names:
                    add(a.name)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                add(base)
                for a in node.names:
                    if f"{base}.{a.name}" in modules:
                        add(f"{base}.{a.name}")
            elif isinstance(node, ast.ClassDef):
                visit(node.body)
            elif isinstance(node, ast.If) and _skipped(node.test):
                visit(node.orelse)
            else:
                for child in ast.iter_child_nodes(node):
                    if isinstance(child, ast.stmt | ast.ExceptHandler | ast.match_case):
                        visit([child] if isinstance(child, ast.stmt) else child.body)

    visit(ast.parse(path.read_text()).body)
    out.discard(name)
    return out


def import_graph(*, in_functions: bool = True) -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    return {n: _imports(p, n, set(files), in_functions=in_functions) for n, p in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := dfs(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := dfs(n)):
            return c
    return None


def test_the_walker_finds_a_cycle_and_real_imports(tmp_path):
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    src = tmp_path / "m.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "import crowdrl.a.b\n"
        "if TYPE_CHECKING:\n    import crowdrl.t\n"
        "def f():\n    from crowdrl.c import d\n"
        "class K:\n    def g(self):\n        try:\n            import crowdrl.e\n"
        "        except ImportError:\n            pass\n"
        "if __name__ == '__main__':\n    import crowdrl.m\n")
    mods = {"crowdrl.a", "crowdrl.a.b", "crowdrl.t", "crowdrl.c", "crowdrl.c.d", "crowdrl.e",
            "crowdrl.m"}
    assert _imports(src, "crowdrl.x", mods, in_functions=True) == {
        "crowdrl.a", "crowdrl.a.b", "crowdrl.c", "crowdrl.c.d", "crowdrl.e"}
    assert _imports(src, "crowdrl.x", mods, in_functions=False) == {"crowdrl.a", "crowdrl.a.b"}
    graph = import_graph()
    assert "crowdrl.experiment.spec" in graph["crowdrl.train"]  # real imports are seen
    assert "crowdrl.experiment" in graph["crowdrl.policy"]  # and the packages on the way


def test_no_import_cycle_in_the_package():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_loading_a_policy_does_not_import_training():
    code = ("import sys, crowdrl.policy, crowdrl.evaluate, crowdrl.render; "
            "print(sorted(m for m in sys.modules if m in ('crowdrl.train', 'torchrl.objectives')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_light_modules_import_neither_torch_nor_gymnasium():
    """The report reads run folders without the library's torch stack or its methods;
    ``crowdrl.envs`` leaves gymnasium to the adapter (``crowdrl/__init__.py`` registers it by
    name)."""
    code = ("import sys, crowdrl.report.cli, crowdrl.train_config, crowdrl.tracking; "
            "print(sorted(m for m in ('torch', 'crowdrl.render', 'crowdrl.methods') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    graph = import_graph(in_functions=False)  # the adapter loads on first use of its names
    assert not {m for m in graph["crowdrl.envs"] if "gym_adapter" in m}
    for mod in ("envs/__init__.py", "envs/crowdnav.py"):
        src = (PKG / mod).read_text()
        assert "import gymnasium" not in src and "from gymnasium" not in src, mod


def test_the_report_imports_no_crowdrl_code_above_it():
    """``crowdrl/report/`` is a floor of its own: besides itself it imports only ``crowdrl.io``
    (file writes); the methods' naming is handed in (`crowdrl.experiment.report`)."""
    def inside(m: str) -> bool:
        return m == "crowdrl.report" or m.startswith("crowdrl.report.")

    for mod, deps in import_graph().items():
        if inside(mod):
            outside = {d for d in deps if not inside(d)} - {"crowdrl", "crowdrl.io"}
            assert not outside, f"{mod} imports {sorted(outside)}"
