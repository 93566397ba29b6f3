"""Participant forms

The screens a participant answers, one after the other on every client that connects:
consent, the six NASA-TLX ratings, the 15 pairwise comparisons (in a random order) and the
thank-you screen. The answers are printed, and the TLX score computed from them.

    python examples/02_participant_forms.py
"""

from __future__ import annotations

import time

import numpy as np
import viser

from station.tlx import presentation_order, weights
from station.ui.participant import ParticipantScreen

server = viser.ViserServer()


@server.on_client_connect
def _(client: viser.ClientHandle) -> None:
    screen = ParticipantScreen(client)

    def after_pairs(ratings: dict[str, int], choices: list) -> None:
        w = weights(choices)
        print(f"client {client.client_id}: weighted TLX "
              f"{sum(w[s] * ratings[s] for s in ratings) / 15:.1f}")
        screen.show_thanks()

    def after_ratings(ratings: dict[str, int]) -> None:
        print(f"client {client.client_id}: ratings {ratings}")
        screen.show_pairs(presentation_order(np.random.default_rng()),
                          lambda choices: after_pairs(ratings, choices))

    def after_consent(agreed: bool) -> None:
        print(f"client {client.client_id}: consent {'given' if agreed else 'declined'}")
        if agreed:
            screen.show_tlx(after_ratings)
        else:
            screen.show_thanks()

    screen.show_consent("## Consent\nThis example stores nothing. Do you agree to take part?",
                        on_agree=lambda: after_consent(True),
                        on_decline=lambda: after_consent(False))


while True:
    time.sleep(10.0)
