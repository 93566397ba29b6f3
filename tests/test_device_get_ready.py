"""A device session's get-ready counts down once the device sends, not before.

Found walking a demo device session: the block was started before the device sent; the
3 s get-ready ran while the participant's screen said "Device not connected", and once the
device was there the first target came at once: the participant never saw the count.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import pytest
from conftest import device_controller, wait_until

from station.session.commands import Consent, Create, StartBlock
from station.ui.console import console_actions

PROTOCOL = """
name = "dev_ready"
title = "Device get-ready test"
description = "One trial after a 1 s get-ready."
participants_per_session = 1

[consent]
version = "g-1"
text = "Synthetic consent."

[task]
distances_m = [0.15]
widths_m = [0.03]

[timing]
get_ready_s = 1.0

[tlx]
enabled = false

[break]
tlx = false

[[blocks]]
kind = "individual"
repeats = 1
"""


@pytest.fixture
def station(tmp_path):
    yield from device_controller(tmp_path, PROTOCOL, "dev_ready.toml")


def test_the_get_ready_waits_for_the_device_and_then_counts_down(station):
    c = station
    c.post(Create(code="P-GR", protocol="dev_ready", input_source="device"))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    c.wait_idle()
    sid = c.engine.session_id
    time.sleep(1.5)  # longer than the get-ready: no device yet
    kinds = [e.kind for e in c.store.events_of(sid)]
    assert "get_ready_started" not in kinds, kinds
    assert c.view.session.get_ready is not None  # still due: the count has not begun

    stop = threading.Event()

    def send():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        seq = 0
        while not stop.is_set():
            s.sendto(struct.pack("<4sBBHIddd", b"STN1", 2, 1, 0, seq, time.monotonic(),
                                 0.0, 0.0), ("127.0.0.1", c.udp_port))
            seq += 1
            time.sleep(0.001)
        s.close()

    sender = threading.Thread(target=send, daemon=True)
    sent_at = time.monotonic()
    sender.start()
    try:
        wait_until(lambda: any(e.kind == "get_ready_started"
                               for e in c.store.events_of(sid)), 10, "the get-ready")
        started = time.monotonic()
        assert started - sent_at < 2.0
        # the first trial is armed only after the count (1 s)
        wait_until(lambda: c.loop.snapshot is not None and c.loop.snapshot.phase == "hold",
                   10, "the first trial armed (hold)")
        assert time.monotonic() - started >= 1.0 - 0.1
    finally:
        stop.set()
        sender.join(5)



def test_a_block_paused_for_the_device_is_not_said_to_need_continue(tmp_path):
    """The console said "the block is paused: press Continue" beside its note that the
    block goes on by itself once the device's stream is back."""
    text = PROTOCOL.replace("get_ready_s = 1.0", "get_ready_s = 0.0")
    made = device_controller(tmp_path, text, "dev_ready.toml")
    c = next(made)
    try:
        c.post(Create(code="P-GR2", protocol="dev_ready", input_source="device"))
        c.post(Consent(agreed=True))
        c.post(StartBlock())  # no device sends: the block pauses for it at once
        c.wait_idle()
        wait_until(lambda: c.view.session.status == "paused", 10, "the pause for the device")
        assert c.view.session.pause_reason == "device_stale"
        reason = console_actions(c.view)["start_block"].reason
        assert "press Continue" not in reason and "goes on by itself" in reason, reason
    finally:
        next(made, None)  # stops the controller, closes the store and the socket
