"""`station serve` and the device ports (the station's, and the next one: participant B's
own): bound at start-up (before any session), printed, refused with one line when taken;
the device limits come from the command line."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import pytest
from conftest import ROOT, wait_until

from station.cli import main


def _free_pair() -> int:
    """A UDP port P with P + 1 free too (at the moment of asking)."""
    for _ in range(100):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        nxt = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            nxt.bind(("127.0.0.1", port + 1))
        except OSError:
            continue
        finally:
            nxt.close()
            probe.close()
        return port
    raise RuntimeError("no two adjacent free UDP ports")


def _serve_with_taken(db, udp_port: int, taken: int) -> int:
    """`station serve --udp-port udp_port` while another socket holds UDP port ``taken``
    (0: a free one); returns the port that was taken."""
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", taken))
    taken = busy.getsockname()[1]
    try:
        assert main(["serve", "--db", str(db), "--protocol", "demo", "--port", "18790",
                     "--udp-port", str(udp_port or taken)]) == 1
    finally:
        busy.close()
    return taken


def test_serve_refuses_a_taken_device_port_with_one_line_and_touches_nothing(tmp_path,
                                                                              capsys):
    db = tmp_path / "s.db"
    port = _serve_with_taken(db, 0, 0)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"UDP 127.0.0.1:{port}" in err and "--udp-port" in err
    assert not db.exists()  # refused before the database was opened


def test_serve_refuses_a_taken_port_for_participant_b_and_releases_the_first(tmp_path,
                                                                           capsys):
    port = _free_pair()
    db = tmp_path / "s.db"
    _serve_with_taken(db, port, port + 1)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"UDP 127.0.0.1:{port + 1}" in err
    assert "participant B" in err and "--udp-port" in err
    assert not db.exists()
    again = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    again.bind(("127.0.0.1", port))  # the station's port was let go
    again.close()


def test_serve_refuses_a_device_port_that_leaves_no_port_for_b(tmp_path, capsys):
    db = tmp_path / "s.db"
    assert main(["serve", "--db", str(db), "--udp-port", "65535"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "next one for participant B" in err and "65535" in err
    assert not db.exists()


@pytest.mark.parametrize("flag,value", [("--device-max-force", "0"),
                                        ("--device-max-force", "nan"),
                                        ("--device-max-position", "-1"),
                                        ("--device-max-position", "inf")])
def test_serve_refuses_bad_device_limits(tmp_path, capsys, flag, value):
    db = tmp_path / "s.db"
    assert main(["serve", "--db", str(db), "--udp-port", "0", flag, value]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag in err and "finite number > 0" in err
    assert not db.exists()


@pytest.mark.slow
def test_serve_binds_and_prints_the_device_port_before_any_session(tmp_path):
    port = _free_pair()
    proc = subprocess.Popen([sys.executable, "-m", "station", "serve", "--db",
                             str(tmp_path / "s.db"), "--port", "18780", "--udp-port", str(port),
                             "--device-max-force", "50"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: list[str] = []
    try:
        wait_until(lambda: lines.append(proc.stdout.readline()) or "device UDP:" in lines[-1],
                   60, "the serve banner's device line")
        assert f"127.0.0.1:{port}" in lines[-1] and "50 N" in lines[-1], lines
        lines.append(proc.stdout.readline())
        assert lines[-1].strip().startswith(f"B's device UDP: 127.0.0.1:{port + 1}"), lines
        # both ports are the station's now, with no session created: a second bind fails
        for taken in (port, port + 1):
            other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            with pytest.raises(OSError):
                other.bind(("127.0.0.1", taken))
            other.close()
    finally:
        proc.send_signal(signal.SIGTERM)  # a clean stop, as Ctrl-C
        proc.wait(30)
    assert proc.returncode == 0
