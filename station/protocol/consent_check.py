"""Does the consent text promise the session the protocol runs? (``station protocol check``)

The consent text is free text written by the study team; a protocol edited later (fewer
repeats, another block) easily leaves it promising something else ("4 sets of 45" in a
protocol of 27-trial blocks). :func:`consent_warnings` reads the counts the text states
and compares them with the blocks:

- "N sets/blocks of M movements/trials/reaches": N against the number of blocks, M
  against every block's trial count;
- "N sets/blocks" alone: N against the number of blocks;
- "N movements/trials/reaches" alone: N must be some block's trial count or the session's
  total.

Numbers may be digits or the words one..twenty. Pure text analysis; warnings, not errors
(the wording may mean something else), printed by ``station protocol check``.
"""

from __future__ import annotations

import re

_WORDS = {w: i for i, w in enumerate(
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen twenty".split())}
_NUM = r"(\d+|" + "|".join(_WORDS) + r")"
_SETS = r"(?:sets?|blocks?|rounds?|series)"
_TRIALS = r"(?:(?:\w+\s+){0,2}?(?:movements?|trials?|reaches|reaching movements?|repetitions?))"
_SETS_OF = re.compile(_NUM + r"\s+" + _SETS + r"\s+of\s+" + _NUM + r"\s+" + _TRIALS, re.I)
_SETS_ALONE = re.compile(_NUM + r"\s+" + _SETS + r"\b", re.I)
_TRIALS_ALONE = re.compile(_NUM + r"\s+" + _TRIALS + r"\b", re.I)


def _n(text: str) -> int:
    return int(text) if text.isdigit() else _WORDS[text.lower()]


def consent_warnings(protocol) -> list[str]:
    """Warnings where the consent text's counts differ from the protocol's blocks."""
    text = " ".join(protocol.consent.text.split())
    n_blocks = len(protocol.blocks)
    per_block = [protocol.block_trial_count(i) for i in range(n_blocks)]
    total = sum(per_block)
    out = []
    used: list[tuple[int, int]] = []
    for m in _SETS_OF.finditer(text):
        used.append(m.span())
        sets, each = _n(m.group(1)), _n(m.group(2))
        if sets != n_blocks:
            out.append(f"consent text says {m.group(0)!r}: the protocol has {n_blocks} blocks")
        if any(c != each for c in per_block):
            out.append(f"consent text says {m.group(0)!r}: the blocks have "
                       f"{'+'.join(map(str, per_block))} trials")

    def inside(span):
        return any(a <= span[0] < b for a, b in used)

    for m in _SETS_ALONE.finditer(text):
        if not inside(m.span()) and _n(m.group(1)) != n_blocks:
            out.append(f"consent text says {m.group(0)!r}: the protocol has {n_blocks} blocks")
    for m in _TRIALS_ALONE.finditer(text):
        if inside(m.span()):
            continue
        k = _n(m.group(1))
        if k not in per_block and k != total:
            out.append(f"consent text says {m.group(0)!r}: the blocks have "
                       f"{'+'.join(map(str, per_block))} trials ({total} in all)")
    return out
