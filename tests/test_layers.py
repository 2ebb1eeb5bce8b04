"""The layers import one way: every module's imports (lazy ones inside functions too) go down or sideways.

The order is written once, in :data:`LAYERS` (``docs/architecture.md`` explains it); a module may import
its own layer (the two plugins excepted: they never import each other) and any lower one, never a higher
one. The test parses the source, so it runs nothing and catches imports on code paths no other test takes.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: Low to high. Each entry: (layer name, top-level packages in it, where their sources live).
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("format", ("gafdata",)),
    ("simulator", ("gafsim",)),
    ("model", ("gafmodel",)),
    ("converters", ("converters",)),
    ("plugins", ("lerobot_policy_gaf", "lerobot_env_gaf")),
    ("application", ("gaf",)),
]
#: Above every layer: nothing in a package imports these (they are not installed).
ABOVE_ALL = ("scripts", "tests", "conftest")
#: Packages of one layer that must not import each other.
SIBLINGS_APART = {"lerobot_policy_gaf": {"lerobot_env_gaf"}, "lerobot_env_gaf": {"lerobot_policy_gaf"}}

RANK = {pkg: rank for rank, (_, pkgs) in enumerate(LAYERS) for pkg in pkgs}
SOURCE_ROOTS = {
    "gafdata": REPO / "gafdata",
    "gafsim": REPO / "gafsim",
    "gafmodel": REPO / "gafmodel",
    "converters": REPO / "converters",
    "lerobot_policy_gaf": REPO / "plugins" / "lerobot_policy_gaf" / "lerobot_policy_gaf",
    "lerobot_env_gaf": REPO / "plugins" / "lerobot_env_gaf" / "lerobot_env_gaf",
    "gaf": REPO / "gaf",
}


def imported_packages(source: str, filename: str) -> list[tuple[int, str]]:
    """``(line, module)`` of every absolute import in ``source``, at any depth (functions, ``if`` blocks)."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def backward_imports(package: str, source: str, name: str) -> list[str]:
    """The imports of module source ``source`` (file ``name``, in ``package``) that break the order,
    as ``name:line: message``."""
    problems = []
    for line, module in imported_packages(source, name):
        target = module.split(".")[0]
        if target in ABOVE_ALL:
            problems.append(f"{name}:{line}: {package} imports {module} (scripts and tests sit above every layer)")
            continue
        if target not in RANK or target == package:
            continue
        if RANK[target] > RANK[package]:
            problems.append(
                f"{name}:{line}: {package} ({LAYERS[RANK[package]][0]}) imports {module} "
                f"({LAYERS[RANK[target]][0]}, a higher layer)"
            )
        elif target in SIBLINGS_APART.get(package, ()):
            problems.append(f"{name}:{line}: {package} imports its sibling {module}")
    return problems


def test_every_layer_package_has_sources() -> None:
    assert set(SOURCE_ROOTS) == set(RANK), "LAYERS and SOURCE_ROOTS name different packages"
    for package, root in SOURCE_ROOTS.items():
        assert (root / "__init__.py").is_file(), f"{package}: no package at {root}"


def package_problems(package: str) -> list[str]:
    return [
        p
        for path in sorted(SOURCE_ROOTS[package].rglob("*.py"))
        for p in backward_imports(package, path.read_text(), str(path.relative_to(REPO)))
    ]


@pytest.mark.parametrize("package", list(SOURCE_ROOTS))
def test_no_import_goes_to_a_higher_layer(package: str) -> None:
    problems = package_problems(package)
    assert not problems, "backward imports:\n" + "\n".join(problems)


def test_the_checker_sees_lazy_imports_and_siblings() -> None:
    source = "import gafdata\nimport torch\n\ndef f():\n    from gaf.cli import main\n    import lerobot_env_gaf\n"
    assert [m for _, m in imported_packages(source, "m.py")] == ["gafdata", "torch", "gaf.cli", "lerobot_env_gaf"]
    assert backward_imports("gafmodel", source, "m.py") == [
        "m.py:5: gafmodel (model) imports gaf.cli (application, a higher layer)",
        "m.py:6: gafmodel (model) imports lerobot_env_gaf (plugins, a higher layer)",
    ]
    assert backward_imports("lerobot_policy_gaf", source, "m.py") == [
        "m.py:5: lerobot_policy_gaf (plugins) imports gaf.cli (application, a higher layer)",
        "m.py:6: lerobot_policy_gaf imports its sibling lerobot_env_gaf",
    ]
    assert backward_imports("gaf", source, "m.py") == []
    assert backward_imports("gaf", "from scripts.reproduce import BUDGETS\n", "m.py") == [
        "m.py:1: gaf imports scripts.reproduce (scripts and tests sit above every layer)"
    ]
