"""Imports only go down: each room of ``station/`` imports only the rooms below it, as
listed in docs/development.md ("What a room imports"). Every ``import station.…`` counts,
also one inside a function."""

from __future__ import annotations

import ast

from conftest import ROOT

PACKAGE = ROOT / "station"

#: room -> the rooms it may import (docs/development.md's table)
MAY_IMPORT: dict[str, set[str]] = {
    "vocabulary": set(), "errors": set(), "robot": set(),
    "tlx": {"errors", "vocabulary"},
    "store": {"errors", "vocabulary"},
    "model": {"errors", "vocabulary", "tlx"},
    "loop": {"errors", "vocabulary", "model"},
    "protocol": {"errors", "vocabulary", "model"},
    "analysis": {"errors", "vocabulary", "model", "protocol", "store"},
    "session": {"errors", "vocabulary", "tlx", "model", "loop", "protocol", "store",
                "analysis"},
    "ui": {"errors", "vocabulary", "tlx", "loop", "protocol", "store", "robot", "analysis",
           "session"},
    "docs": {"protocol", "store"},
    "bench": {"errors"},
    "cli": {"errors", "vocabulary", "protocol", "store", "analysis", "session", "ui", "bench"},
    "__main__": {"cli"},
}
#: Arrows across the floors allowed by name (none: the batch kernel, which reproduces the
#: scalar core's trials, lives in loop/ beside it).
EXCEPTIONS: set[tuple[str, str]] = set()


def _module(path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(path, module: str) -> set[str]:
    """The ``station.…`` modules a file imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                out.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                out.add(node.module)
    return {m for m in out if m.startswith("station.")}


def _room(module: str) -> str:
    return module.split(".")[1]


def test_every_room_imports_only_the_rooms_below_it():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module(path)
        if module == "station":
            continue
        room = _room(module)
        assert room in MAY_IMPORT, f"{module}: a room the table does not know"
        for target in sorted(_imported(path, module)):
            other = _room(target)
            if other != room and other not in MAY_IMPORT[room] and \
                    (module, other) not in EXCEPTIONS:
                upward.append(f"{module} imports {target}")
    assert upward == []


def test_the_table_is_the_documented_one():
    text = (ROOT / "docs" / "development.md").read_text(encoding="utf-8")
    section = text[text.index("### What a room imports"):text.index("## Threads")]
    for room, allowed in MAY_IMPORT.items():
        if room == "__main__":
            continue
        row = next(line for line in section.splitlines()
                   if line.startswith("| `") and f"`{room}" in line.split("|")[1])
        named = {w.strip("`,;() ") for w in row.split("|")[2].split()}
        assert allowed <= named, (room, allowed - named)
