"""The names of the block kinds in the report's figures and tables.

A robot kind's label carries the leader coefficients K_l its blocks were run with, as
stored in ``blocks.leader_coefficient`` (the protocol's own values, e.g. ``robot follower
(K_l = 0.75)`` for the built-in protocols, ``(K_l = 0.5)`` for a protocol that sets 0.5);
a kind whose pooled blocks used several values lists them all. Nothing here assumes the
default coefficients.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from station.vocabulary import BLOCK_KINDS

#: The plain name of each block kind (without coefficients).
KIND_NAME: dict[str, str] = {"individual": "individual", "robot_follower": "robot follower",
                             "robot_equal": "robot equal", "robot_leader": "robot leader",
                             "dyad": "human dyad"}


def kind_labels(blocks: Iterable[Mapping[str, Any]]) -> dict[str, str]:
    """Kind -> two-line label (name, then ``(K_l = ...)`` when the kind's blocks in
    ``blocks`` stored a coefficient); every kind of :data:`BLOCK_KINDS` has a label.

    ``blocks``: block rows with ``kind`` and ``leader_coefficient`` (null without a robot
    partner), e.g. :attr:`station.analysis.load.Pooled.blocks`."""
    coefficients: dict[str, set[float]] = {}
    for b in blocks:
        if b["leader_coefficient"] is not None:
            coefficients.setdefault(str(b["kind"]), set()).add(float(b["leader_coefficient"]))
    labels = {}
    for kind in BLOCK_KINDS:
        values = sorted(coefficients.get(kind, ()))
        labels[kind] = KIND_NAME[kind] + (
            f"\n(K_l = {', '.join(f'{v:g}' for v in values)})" if values else "")
    return labels


def one_line(label: str) -> str:
    """A label of :func:`kind_labels` on one line (legends and tables)."""
    return label.replace("\n", " ")
