"""Row transforms for anonymized exports: pseudonyms for codes, no consent text.

Rules: ``participants.code`` becomes ``P001``, ``P002``, ... in id order (stable for a
given database); ``consents.consent_text`` and ``sessions.protocol_text`` (which holds the
consent text too) are left out; inside JSON columns every participant code is replaced by
its pseudonym and every consent text by ``[consent text removed]``.
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections.abc import Sequence
from typing import Any

#: ``(table, column)`` left out of anonymized exports.
#: (``consents.confirmed_by``: the user name of the operator who recorded a paper form)
DROPPED_COLUMNS = frozenset({("consents", "consent_text"), ("sessions", "protocol_text"),
                             ("consents", "confirmed_by")})
#: Tables left out of anonymized exports entirely: a simulated person's generator
#: parameters would tell synthetic from real participants and are not study data.
DROPPED_TABLES = frozenset({"synthetic_truth"})
REMOVED_CONSENT = "[consent text removed]"


class Anonymizer:
    """Built from one database snapshot; rewrites rows of any table."""

    def __init__(self, codes: dict[int, str], consent_texts: Sequence[str]) -> None:
        width = max(3, len(str(len(codes))))
        self.pseudonyms = {pid: f"P{rank:0{width}d}" for rank, pid in enumerate(sorted(codes), 1)}
        by_code = {codes[pid]: self.pseudonyms[pid] for pid in codes}
        by_text = {text: REMOVED_CONSENT for text in consent_texts}
        self._replacements = {**by_code, **by_text}
        needles = sorted(self._replacements, key=len, reverse=True)
        self._pattern = re.compile("|".join(map(re.escape, needles))) if needles else None

    @classmethod
    def from_connection(cls, conn: sqlite3.Connection) -> Anonymizer:
        """Collect codes and consent texts (call inside the export's read transaction)."""
        codes = dict(conn.execute("SELECT id, code FROM participants"))
        texts = [r[0] for r in conn.execute("SELECT DISTINCT consent_text FROM consents")]
        return cls(codes, texts)

    def scrub_text(self, text: str) -> str:
        """Replace every participant code and consent text inside ``text`` (one pass)."""
        if self._pattern is None:
            return text
        return self._pattern.sub(lambda m: self._replacements[m.group(0)], text)

    def scrub_json(self, text: str | None) -> str | None:
        """Scrub the strings (values and keys) of a JSON document; keep it valid JSON."""
        if text is None:
            return None
        return json.dumps(self._walk(json.loads(text)), sort_keys=True, separators=(",", ":"))

    def _walk(self, value: Any) -> Any:
        if isinstance(value, str):
            return self.scrub_text(value)
        if isinstance(value, list):
            return [self._walk(v) for v in value]
        if isinstance(value, dict):
            return {self.scrub_text(k): self._walk(v) for k, v in value.items()}
        return value

    def row_transform(self, table: str, names: Sequence[str], json_names: set[str]):
        """A function mapping a row tuple of ``table`` (columns ``names``) to its export form."""
        code_at = names.index("code") if table == "participants" else None
        id_at = names.index("id") if table == "participants" else None
        json_at = [i for i, n in enumerate(names) if n in json_names]
        if code_at is None and not json_at:
            return None

        def transform(row: tuple) -> tuple:
            out = list(row)
            if code_at is not None:
                out[code_at] = self.pseudonyms[row[id_at]]
            for i in json_at:
                out[i] = self.scrub_json(out[i])
            return tuple(out)

        return transform
