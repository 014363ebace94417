"""The package's import graph has no circle: the imports between rombrl_lite modules (read from
the source with ast, so nothing is imported) form a DAG, both the module-level ones alone and all
of them, those inside functions (lazy imports) included."""

import ast
from pathlib import Path

import pytest

import rombrl_lite

PACKAGE = Path(rombrl_lite.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str, nested: bool) -> set[str]:
    """Modules of the package that ``path`` imports: at module level only, or anywhere in it
    (inside functions too) when ``nested``."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    tree = ast.parse(path.read_text())
    for block in [n for n in tree.body if _type_checking_only(n)]:
        tree.body.remove(block)  # never executed: names for the type checker only
    for node in ast.walk(tree) if nested else tree.body:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("rombrl_lite")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target.startswith("rombrl_lite"):
                found.add(target)
                found |= {f"{target}.{a.name}" for a in node.names}
    return found


def _type_checking_only(node: ast.stmt) -> bool:
    """``if TYPE_CHECKING:`` at module level: imports that never run."""
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) \
        and node.test.id == "TYPE_CHECKING" and not node.orelse


def graph(nested: bool = False) -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {name: {m for m in _imports(path, name, nested) if m in modules and m != name}
            for name, path in modules.items()}


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_a_known_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("nested", [False, True], ids=["module_level", "with_lazy_imports"])
def test_the_package_has_no_import_circle(nested):
    edges = graph(nested)
    assert "rombrl_lite.algorithms" in edges and edges["rombrl_lite.algorithms"], \
        "the graph reader found no imports"
    # config imports the settings nodes from the modules they configure, and those modules
    # name ExperimentConfig for the type checker only: seen neither way
    assert "rombrl_lite.algorithms" in edges["rombrl_lite.config"]
    assert "rombrl_lite.config" not in edges["rombrl_lite.algorithms"]
    # the CLI reads the notebooks' pipeline only inside its commands: seen exactly when nested
    assert ("rombrl_lite.figures" in edges["rombrl_lite.cli"]) == nested
    assert _cycle(edges) is None, f"import circle: {' -> '.join(_cycle(edges))}"
