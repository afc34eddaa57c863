"""Dependencies point down: a module imports only from lower layers or from its own
component (docs/ARCHITECTURE.md, "Layers"). Every import in src/ is read, including the
lazy ones inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "alohakit"

#: component -> layer; a component is a top-level module or sub-package of alohakit.
#: The same table, as a picture, is in docs/ARCHITECTURE.md.
LAYERS: dict[str, int] = {
    "__init__": 0, "robot": 0, "memory": 0, "devices": 0, "weights": 0, "hub": 0,
    "data": 1, "sim": 1,
    "policies": 2, "hardware": 2, "scripted": 2, "gym_aloha_env": 2,
    "metrics": 3, "checkpoint": 3, "plots": 3, "process_group": 3, "train_config": 3,
    "train": 4, "evaluate": 4, "record_sim": 4, "lerobot_policy": 4,
    "protocol": 5, "train_baselines": 5,
    "evaluate_run": 6,
    "experiment": 7,
    "commands": 8,
    "cli": 9, "__main__": 10,
}


def component(module: str) -> str:
    """'alohakit.sim.env' -> 'sim'; 'alohakit' -> '__init__'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every alohakit import in ``path``."""
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    return imports_in(path.read_text(), package)


def imports_in(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every alohakit import in ``source``, a module of ``package``."""
    tree = ast.parse(source)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
    return [(line, name) for line, name in found if name == "alohakit" or name.startswith("alohakit.")]


SOURCES = sorted(SRC.rglob("*.py"))


def test_every_component_has_a_layer():
    unknown = sorted({component(module_name(p)) for p in SOURCES} - set(LAYERS))
    assert not unknown, (f"components without a layer: {unknown}; add them to LAYERS in {__file__} "
                         "and to docs/ARCHITECTURE.md")


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_point_down(path):
    own = component(module_name(path))
    bad = [
        f"{path.relative_to(SRC)}:{line} imports {name} (layer {LAYERS.get(component(name))} "
        f"{component(name)!r}, not below layer {LAYERS.get(own)} {own!r})"
        for line, name in imported_modules(path)
        if upward(own, name)
    ]
    assert not bad, "\n".join(bad)


def upward(own: str, name: str) -> bool:
    return component(name) not in (own, "__init__") and not LAYERS.get(component(name), 99) < LAYERS.get(own, -1)


def test_the_check_sees_upward_and_relative_imports():
    # The rule itself, on a module written to break it: sim importing the trainer lazily.
    source = "from . import env\ndef f():\n    from ...train import train\n    import alohakit.robot\n"
    found = imports_in(source, "alohakit.sim.sub")
    assert found == [(1, "alohakit.sim.sub"), (3, "alohakit.train"), (4, "alohakit.robot")]
    assert [upward("sim", name) for _, name in found] == [False, True, False]


MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(SRC)))
def test_files_and_functions_stay_short(path):
    source = path.read_text()
    lines = len(source.splitlines())
    assert lines <= MAX_FILE_LINES, f"{path.relative_to(SRC)} has {lines} lines; split it by component"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path.relative_to(SRC)}: functions over {MAX_FUNCTION_LINES} lines: {', '.join(long)}"
