"""The package's layers: every import in millsim/ (at module level or inside a function) points to
the same layer or a lower one, and the packages of one layer do not import each other in a
circle. Read from the sources with ast, without importing them."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "millsim"

#: Lowest first. A module belongs to the first entry its dotted name equals or lies under.
LAYERS = [
    ("base", ["millsim.errors", "millsim.files", "millsim.tolerance", "millsim.arrays", "millsim.version"]),
    ("compile", ["millsim.compile"]),
    ("geometry and toolpaths", ["millsim.geometry", "millsim.toolpath"]),
    ("engine", ["millsim.engine"]),
    ("milling", ["millsim.milling"]),
    ("jobs and the public Booleans", ["millsim.job", "millsim.boolean"]),
    ("the package's face", ["millsim", "millsim.__main__"]),
]


def _modules():
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def layer_of(module: str) -> tuple[int, str]:
    """(the layer's rank, the group it belongs to: the package or module named in LAYERS)."""
    best = None
    for rank, (_, names) in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best[1])):
                best = (rank, name)
    if best is None:
        raise AssertionError(f"{module}: in no layer of tests/test_layers.py")
    return best


def imports_of(module: str, path: Path):
    """(line, imported millsim module) for every import statement in the file, anywhere in it."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "millsim" or alias.name.startswith("millsim."):
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if not (source == "millsim" or source.startswith("millsim.")):
                continue
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                yield node.lineno, sub if sub in MODULES else source


def test_every_module_has_a_layer():
    for module in MODULES:
        layer_of(module)


def test_no_upward_import():
    upward = []
    for module, path in MODULES.items():
        rank, _ = layer_of(module)
        for line, target in imports_of(module, path):
            if target not in MODULES:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {target} is no module of millsim")
                continue
            other, _ = layer_of(target)
            if other > rank:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {module} ({LAYERS[rank][0]}) imports "
                              f"{target} ({LAYERS[other][0]})")
    assert not upward, "\n".join(upward)


def test_no_circle_between_the_groups_of_a_layer():
    """Within a layer, the groups (packages or base modules) import each other one way only."""
    edges = {}
    for module, path in MODULES.items():
        rank, group = layer_of(module)
        for _, target in imports_of(module, path):
            if target in MODULES:
                other_rank, other = layer_of(target)
                if other_rank == rank and other != group:
                    edges.setdefault(group, set()).add(other)
    for group, targets in edges.items():
        for other in targets:
            assert group not in edges.get(other, set()), f"{group} and {other} import each other"


def test_the_check_sees_an_upward_import(tmp_path):
    """The test fails on what it is there to catch: an engine module importing the simulation
    inside a function."""
    path = tmp_path / "bad.py"
    path.write_text("def f():\n    from millsim.milling.simulation import Simulation\n    return Simulation\n")
    found = [(line, target) for line, target in imports_of("millsim.engine.bad", path)]
    assert found == [(2, "millsim.milling.simulation")]
    assert layer_of("millsim.milling.simulation")[0] > layer_of("millsim.engine.bad")[0]


@pytest.mark.parametrize("name", ["Mesh", "check", "Simulation", "load_job"])
def test_public_names(name):
    import millsim

    assert getattr(millsim, name) is not None


def test_public_booleans():
    import millsim.boolean as mb

    for name in ("union", "intersection", "difference", "as_mesh", "validate"):
        assert callable(getattr(mb, name))
