"""The device line of the operator console and the participant screen of a device
session, as Chromium shows them (over viser's websocket), against a real device process.

* The console's device line turns STALE within 100 ms of the device's last packet and
  back to live when the stream resumes; it refreshes on its own (no session event in
  between). The times are the page's own (``Date.now()`` in a MutationObserver) against the
  sender's wall clock on the same host.
* A device session's participant screen says "Device not connected" while the stream is
  stale and shows the device's instructions once it is back (the paused block then goes
  on by itself).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

import pytest
from conftest import wait_until

from station.session.commands import Consent, Create, StartBlock

from .conftest import TIMEOUT_MS, log_in, wait_for_text

# Sends force packets at 1 kHz until the file argv[2] exists; prints the wall time of its
# last packet.
SENDER = r"""
import os, socket, struct, sys, time
port, stop = int(sys.argv[1]), sys.argv[2]
P = struct.Struct("<4sBBHIddd")
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
seq, last = 0, 0.0
print("sending", flush=True)
while not os.path.exists(stop):
    s.sendto(P.pack(b"STN1", 2, 1, 0, seq, time.monotonic(), 0.0, 0.0), ("127.0.0.1", port))
    last = time.time()
    seq += 1
    time.sleep(0.001)
print(repr(last), flush=True)
"""

# Records, in the page, when the device line turns stale ("STALE: F_h = 0", or "not connected:
# no packet yet" before the first packet) and live again.
OBSERVER = """
() => {
  window.__stale = [];
  window.__live = [];
  window.__lastStale = null;
  const check = () => {
    const text = document.body.textContent;  // no packet yet counts as stale too
    const stale = text.includes('STALE: F_h = 0') || text.includes('not connected: no packet yet');
    if (stale !== window.__lastStale) {
      (stale ? window.__stale : window.__live).push(Date.now());
      window.__lastStale = stale;
    }
  };
  new MutationObserver(check).observe(document.body,
                                      {subtree: true, childList: true, characterData: true});
  check();
}
"""


class Device:
    """The sender process (a device driver of its own)."""

    def __init__(self, port: int, folder):
        self.stop_file = folder / f"stop-{time.monotonic_ns()}"
        self.proc = subprocess.Popen([sys.executable, "-c", SENDER, str(port),
                                      str(self.stop_file)], stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "sending"

    def stop(self) -> float:
        """Stop sending; the wall time [s] of the last packet."""
        self.stop_file.touch()
        out = self.proc.communicate(timeout=20)[0]
        return float(out.split()[-1])


def _device_session(station):
    c = station.controller
    c.post(Create(code="P-UDP", protocol="demo", input_source="device"))
    c.wait_idle()
    assert c.device is not None
    return c


@pytest.mark.slow
def test_the_console_device_line_says_stale_within_100_ms_and_clears(station_factory,
                                                                       tmp_path, request):
    station = station_factory()
    op = station.open_page("operator")
    log_in(op.page, station.app.token)
    wait_for_text(op.page, "Create session")
    c = _device_session(station)
    wait_for_text(op.page, "not connected: no packet yet")
    op.page.evaluate(OBSERVER)
    delays = []
    for k in range(3):
        device = Device(c.device.port, tmp_path)
        request.addfinalizer(device.proc.kill)  # a failed wait must not leave it sending
        started = time.time()
        op.page.wait_for_function(f"window.__live.some(t => t > {1000 * started})",
                                  timeout=TIMEOUT_MS)
        wait_for_text(op.page, "live, ")
        # the line keeps refreshing while nothing else happens: the received count grows
        first = op.page.get_by_text("Device slot 0").first.text_content()
        wait_until(lambda: op.page.get_by_text("Device slot 0").first.text_content() != first,
                   10.0, "the device line refreshing on its own")
        last_ms = 1000 * device.stop()
        # the first STALE after the last packet (a loaded machine may also hold the sender
        # up for 50 ms while it runs: that shows STALE too, and is not this one)
        seen_ms = op.page.wait_for_function(
            f"window.__stale.find(t => t > {last_ms})", timeout=TIMEOUT_MS).json_value()
        delays.append((seen_ms - last_ms) / 1000.0)
    print(f"STALE shown {[f'{1000 * d:.0f} ms' for d in delays]} after the last packet")
    # the stale rule is 50 ms; the line follows within a UI frame (1/64 s) and the websocket
    assert statistics.median(delays) <= 0.100, delays
    # (under load a stall of the loop process itself can make it a little earlier: the
    # last packet it read is older than the last one sent)
    assert all(0.0 < d < 0.5 for d in delays), delays
    assert op.page.get_by_text("STALE: F_h = 0").first.is_visible()


@pytest.mark.slow
def test_the_participant_screen_of_a_device_session_says_when_the_device_is_lost(
        station_factory, tmp_path):
    station = station_factory()
    participant = station.open_page("participant")
    logged: list[str] = []  # the page's console: no GUI update of a removed component
    participant.page.on("console", lambda msg: logged.append(msg.text))
    c = _device_session(station)
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    c.wait_idle()
    # no packet yet: the block is paused for the device, and the participant is told
    wait_for_text(participant.page, "Device not connected")
    device = Device(c.device.port, tmp_path)
    try:
        # the stream is back: the block goes on by itself, with the device's instructions
        wait_for_text(participant.page, "handle of the device")
        assert not participant.page.get_by_text("Device not connected").first.is_visible()
        assert not participant.page.get_by_text("Drag anywhere").count()
    finally:
        device.stop()
    wait_for_text(participant.page, "Device not connected")
    assert not [m for m in logged if "non-existent component" in m], logged
