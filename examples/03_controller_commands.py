"""Controller commands

The live station without a browser: a `StationController` on a fresh database runs the
`demo` protocol's first block with the simulated participant as input, driven by the same
typed commands the operator console posts, and prints what its view says. The loop runs at
1 kHz in its own process, in real time: the block takes about half a minute.

    python examples/03_controller_commands.py /tmp/example.db

The loop process is started with ``spawn``, which imports this file again in the child:
everything therefore runs under ``if __name__ == "__main__"``.
"""

from __future__ import annotations

import sys
import time

from station.protocol.load import load_protocol
from station.session.commands import Abort, Consent, Create, StartBlock
from station.session.controller import StationController
from station.store.db import Store
from station.vocabulary import InputSource, SessionStatus


def main(db: str) -> None:
    store = Store.open(db)
    demo = load_protocol("demo")
    controller = StationController(store, demo, udp_port=0)
    controller.start()
    controller.post(Create(code="P-EXAMPLE", input_source=InputSource.SIMULATED, seed=1))
    controller.post(Consent(agreed=True))
    controller.post(StartBlock())
    shown, note, running = None, "", True
    while running:
        view = controller.view  # one whole, consistent view (replaced after every command)
        s = view.session
        running = s is None or s.status != SessionStatus.BREAK
        if s is not None and s.last_trial is not None and s.last_trial != shown:
            shown = s.last_trial
            mt = "-" if shown.movement_time_s is None else f"{shown.movement_time_s:.2f} s"
            print(f"trial {shown.ordinal + 1}: {shown.outcome}, movement time {mt}")
        if view.message != note:
            note = view.message
            print("note:", note)
        time.sleep(0.2)
    print(f"block done; the participant's screen shows {view.screen.value!r} (NASA-TLX next)")
    controller.post(Abort(reason="example over"))
    controller.stop()
    store.close()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "example.db")
