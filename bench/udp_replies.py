"""Replies per packet from the station's own loop process (docs/udp.md, "Station -> device").

A real StationController with the device port bound first (as ``station serve`` binds it)
runs a device session of a short protocol; a client in this process sends force packets
at 500, 1000 and 2000 Hz for 5 s each (busy-waiting its send times) and reads every reply
after each send, as the documented minimal client does. The loop replies at most once per
step, to the newest packet it read in that step, so the share of packets answered is the
share of steps that read a new packet. ``--trial``: consent and start the block, so the
loop runs trials (the point rests at the start under zero force: hold, reach, timeout);
without it, the session waits for consent (no trial armed).

    python bench/udp_replies.py [--trial]
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

PROTOCOL = (ROOT / "tests" / "test_device_contract.py").read_text(encoding="utf-8") \
    .split('PROTOCOL = """')[1].split('"""')[0]


def measure(port: int, rate_hz: int, seconds: float = 5.0) -> tuple[int, int]:
    from station.loop import udp_input as ui

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    sent = got = 0
    t0 = next_t = time.monotonic()
    while time.monotonic() - t0 < seconds:
        s.sendto(ui.pack_packet(1, 0, sent, time.monotonic(), 0.0, 0.0), ("127.0.0.1", port))
        sent += 1
        next_t += 1.0 / rate_hz
        while time.monotonic() < next_t:
            pass
        try:
            while True:
                s.recv(512)
                got += 1
        except BlockingIOError:
            pass
    time.sleep(0.2)
    try:
        while True:
            s.recv(512)
            got += 1
    except BlockingIOError:
        pass
    s.close()
    return got, sent


def main() -> None:
    from conftest import device_controller
    from station.session.commands import Consent, Create, StartBlock

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trial", action="store_true", help="run trials (else no trial armed)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        gen = device_controller(Path(tmp), PROTOCOL, "contract.toml")
        c = next(gen)
        c.post(Create(code="P-R", protocol="contract", input_source="device"))
        if args.trial:
            c.post(Consent(agreed=True))
            c.post(StartBlock())
        c.wait_idle(30)
        load = os.getloadavg()[0]
        for rate in (500, 1000, 2000):
            got, sent = measure(c.udp_port, rate)
            print(f"{'trial' if args.trial else 'no trial'}, {rate} Hz: {got} replies to "
                  f"{sent} packets = {100 * got / sent:.1f} % (load {load:.1f})")
        for _ in gen:
            pass


if __name__ == "__main__":
    main()
