"""The documents in docs/: the generated ones are current, and every relative link resolves."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from station import docs

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("rel", sorted(docs.GENERATED))
def test_generated_document_is_current(rel: str) -> None:
    committed = (ROOT / rel).read_text(encoding="utf-8")
    assert committed == docs.GENERATED[rel](), f"{rel} is stale: run python -m station.docs"


def test_protocols_document_names_every_key_of_every_table() -> None:
    from station.protocol.models import Protocol

    text = (ROOT / "docs" / "protocols.md").read_text(encoding="utf-8")
    for name, field in Protocol.model_fields.items():
        assert f"| `{field.alias or name}` |" in text
        sub = docs._model_of(field.annotation)
        for key in (sub.model_fields if sub else {}):
            assert f"| `{key}` |" in text, (name, key)


def test_the_data_dictionary_document_holds_every_column() -> None:
    from station.store.dictionary import COLUMNS

    text = (ROOT / "docs" / "data_dictionary.md").read_text(encoding="utf-8")
    for col in COLUMNS:
        assert f"## `{col.table}`" in text and f"| `{col.name}` |" in text


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", ROOT / "bench" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        file = target.split("#", 1)[0]
        assert (path.parent / file).exists(), f"{path.name}: broken link {target}"
