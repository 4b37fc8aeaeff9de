"""The package's layers: a subpackage imports only from layers below its own, so the scene
generator never depends on planning and the networks never depend on the simulator."""

from __future__ import annotations

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "ecl_jax"
# Lower numbers are lower layers; a module may import its own subpackage and lower layers only.
# cli is the launchers' plumbing, above everything the launchers call.
LAYERS = {
    "actions": 0, "files": 0, "geodesic": 0,
    "scenes": 1,
    "render": 2, "models": 2,
    "sim": 3, "perception": 3,
    "mapping": 4, "planning": 4, "rl": 4,
    "agents": 5, "pretrain": 5,
    "recognition": 6, "explorer": 6,
    "discriminator": 7,
    "cli": 8,
}


def _imported_subpackages(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name.split(".")[1] for name in names if name.startswith("ecl_jax.")}


def test_every_subpackage_has_a_layer():
    found = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
             if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()}
    assert found == set(LAYERS), f"add the new subpackages to LAYERS: {sorted(found ^ set(LAYERS))}"


def test_imports_go_down_the_layers():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE)
        own = relative.parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for other in _imported_subpackages(path):
            if other != own and LAYERS[other] >= LAYERS[own]:
                upward.append(f"{relative} imports ecl_jax.{other}")
    assert not upward, "imports that go up or across the layers:\n" + "\n".join(upward)
