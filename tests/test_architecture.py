"""Dependencies point one way: plant <- mpc <- study."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {"plant": {"mpc", "study"}, "mpc": {"study"}}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_one_way(package):
    for path in (REPO / package).rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in FORBIDDEN[package], f"{path} imports {name}"


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its file (lazy imports inside
    functions included). ``from package import name`` counts as importing the submodule
    ``package.name`` where that is a module, else the package."""
    modules = {module_name(p): p for pkg in ("plant", "mpc", "study") for p in (REPO / pkg).rglob("*.py")}
    graph = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative import
                    anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles_between_modules_lazy_imports_included():
    assert cycles(import_graph()) == []


def test_the_cycle_check_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    graph = import_graph()
    assert "mpc.layout" in graph["mpc.parameters"] and "study.cli.common" in graph["study.cli.analyses"]


#: Import names of the declared distributions where they differ from the distribution's name.
IMPORT_NAMES = {"coolprop": "CoolProp", "dask[distributed]": "dask"}


def test_every_directly_imported_package_is_declared():
    """Each third-party package that plant/, mpc/ or study/ imports (lazily too) is a declared
    dependency of pyproject.toml (distributed comes with dask[distributed])."""
    import re
    import sys
    import tomllib
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = set()
    for spec in project["dependencies"]:
        name = re.match(r"[A-Za-z0-9_.\-\[\]]+", spec).group(0).lower()
        declared.add(IMPORT_NAMES.get(name, name.split("[")[0]).lower())
        if name == "dask[distributed]":
            declared.add("distributed")
    imported = set()
    for folder in ("plant", "mpc", "study"):
        for path in (REPO / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported.update(a.name.split(".")[0] for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    imported.add(node.module.split(".")[0])
    third_party = {m for m in imported if m not in sys.stdlib_module_names and m not in ("plant", "mpc", "study")}
    assert sorted(m for m in third_party if m.lower() not in declared) == []


def test_the_plant_knows_nothing_of_the_studys_families_or_commands():
    """plant/ says which signals a plant lacks; the study decides what a family needs."""
    import re
    names = r"\b(clutch-only|full-setpoint|thermostat|acstudy (simulate|run|study|report|identify|mismatch))\b"
    found = [str(p.relative_to(REPO)) for p in (REPO / "plant").rglob("*.py")
             if p.name not in ("peers.py", "baseline.py") and re.search(names, p.read_text())]
    assert found == []


def test_no_module_is_over_400_lines():
    long = {str(p.relative_to(REPO)): n for pkg in ("plant", "mpc", "study") for p in (REPO / pkg).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 400}
    assert long == {}
