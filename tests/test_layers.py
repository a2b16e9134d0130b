"""The package's layers: nothing imports from a layer above it, nor a private name of another layer.

Read from the source (``ast``), so it costs no compilation.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "se3jax"

# Bottom to top; packages of one rank do not import each other.
RANK = {
    "se3jax._util": 0,
    "se3jax.lie": 1,
    "se3jax._linalg": 1,
    "se3jax._solver": 2,
    "se3jax._model": 3,
    "se3jax._methods": 4,
    "se3jax": 5,  # the public API (__init__)
    "se3jax.cli": 6,
}


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and f"se3jax.{parts[1]}" in RANK:
        return f"se3jax.{parts[1]}"
    return "se3jax"


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: pathlib.Path):
    """(imported module, imported names) for every se3jax import in a file."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "se3jax" or node.module.startswith("se3jax."):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    # `from pkg import module` imports the module.
                    if (
                        (ROOT.parent / sub.replace(".", "/"))
                        .with_suffix(".py")
                        .exists()
                    ):
                        yield sub, None
                    else:
                        yield node.module, alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "se3jax" or alias.name.startswith("se3jax."):
                    yield alias.name, None


FILES = sorted(ROOT.rglob("*.py"))


def test_every_module_belongs_to_a_layer():
    top = {p.name for p in ROOT.glob("*.py")}
    assert top == {"__init__.py"}, f"modules outside the layer folders: {top}"
    for p in ROOT.iterdir():
        if p.is_dir() and p.name != "__pycache__":
            assert f"se3jax.{p.name}" in RANK, p


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_go_down_the_layers(path):
    me = _layer(_module_name(path))
    for module, name in _imports(path):
        other = _layer(module)
        if other == me:
            continue
        assert RANK[other] < RANK[me], f"{path.name} ({me}) imports {module} ({other})"
        last = module.rsplit(".", 1)[-1] if name is None else name
        assert not last.startswith("_"), (
            f"{path.name} ({me}) imports the private {module}:{name} of {other}"
        )
        if me == "se3jax.cli":
            # The command line is an application: the public API only.
            assert RANK[other] in (1, 5), f"{path.name} imports {module}"
