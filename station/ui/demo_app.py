"""A small demo of the browser building blocks, also the browser tests' app.

Every client that connects gets a :class:`ParticipantScreen` with the task
view, whose white point moves in a circle, and the operator login. A client
that logs in with the token gets the :class:`OperatorConsole` instead; its
buttons switch every participant between the demo screens. Nothing is stored:
what participants answer is kept in :attr:`DemoApp.log` and the console can
download it as JSON.

Run: ``python -m station.ui.demo_app --db /tmp/demo.sqlite`` and open the URL.
The token is in ``/tmp/demo.sqlite.token``.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import threading
import time

import numpy as np
import viser

from station.ui.auth import LoginThrottle, load_or_create_token
from station.ui.layout import TaskGeometry
from station.ui.operator import ConsoleAction, OperatorConsole, OperatorLogin
from station.tlx import presentation_order
from station.ui.participant import ParticipantScreen

DEMO_GEOMETRY = TaskGeometry(
    start_xy=(0.0, 0.0),
    target_xy=(0.0, 0.25),
    target_radius_m=0.015,
    obstacle_a=(-0.02, 0.125),
    obstacle_b=(0.02, 0.125),
    point_radius_m=0.004,
)
DEMO_CONSENT = (
    "## Consent\nThis is a demonstration of the station. No data is stored.\n\n"
    "Do you agree to take part?"
)
CIRCLE_CENTER = (0.0, 0.125)
CIRCLE_RADIUS_M = 0.06
CIRCLE_PERIOD_S = 4.0
FRAME_S = 1 / 60


def point_on_circle(t: float) -> tuple[float, float]:
    """Demo point position (m) at time ``t`` (s)."""
    phase = 2 * math.pi * t / CIRCLE_PERIOD_S
    return (
        CIRCLE_CENTER[0] + CIRCLE_RADIUS_M * math.cos(phase),
        CIRCLE_CENTER[1] + CIRCLE_RADIUS_M * math.sin(phase),
    )


class DemoApp:
    """A running demo server.

    ``new_screens`` receives each new participant screen as it is created, so
    a test can take the screen of the page it just opened.
    """

    def __init__(self, token: str, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.token = token
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        self.url = f"http://{host}:{self.port}/"
        self.screens: dict[int, ParticipantScreen] = {}
        self.consoles: dict[int, OperatorConsole] = {}
        self.logins: dict[int, OperatorLogin] = {}
        self.new_screens: queue.Queue[ParticipantScreen] = queue.Queue()
        self.log: list[dict] = []
        self.moving = True
        """While True the motion thread moves the point of every screen showing the task."""
        self._throttle = LoginThrottle()
        self._rng = np.random.default_rng()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._motion, name="demo-motion", daemon=True)
        self._thread.start()

    # -- clients -------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        screen = ParticipantScreen(client)
        screen.show_task(DEMO_GEOMETRY)
        login = OperatorLogin(client, self.token, self._on_login, throttle=self._throttle)
        with self._lock:
            self.screens[client.client_id] = screen
            self.logins[client.client_id] = login
        self.new_screens.put(screen)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self.screens.pop(client.client_id, None)
            self.consoles.pop(client.client_id, None)
            self.logins.pop(client.client_id, None)

    def _on_login(self, client: viser.ClientHandle) -> None:
        with self._lock:
            screen = self.screens.pop(client.client_id, None)
        if screen is not None:
            screen.close()
        console = OperatorConsole(client, self._actions(client), audit=self._record_action)
        with self._lock:
            self.consoles[client.client_id] = console
        self._refresh_status()

    # -- what the operator can do -----------------------------------------------------------
    def _actions(self, client: viser.ClientHandle) -> dict[str, list[ConsoleAction]]:
        return {
            "New session": [ConsoleAction("Show consent", self.show_consent_all)],
            "Block": [
                ConsoleAction("Show task", self.show_task_all),
                ConsoleAction("Show NASA-TLX", self.show_tlx_all),
                ConsoleAction("Show pairwise comparisons", self.show_pairs_all),
            ],
            "Break": [
                ConsoleAction("Start break", self.start_break_all, input_label="Minutes"),
            ],
            "Data": [
                ConsoleAction("Download answers (JSON)", lambda: self.download_log(client)),
                ConsoleAction("Show thank-you", self.show_thanks_all, confirm=True),
            ],
        }

    def _participants(self) -> list[ParticipantScreen]:
        with self._lock:
            return list(self.screens.values())

    def _record(self, client_id: int, kind: str, value: object) -> None:
        with self._lock:
            self.log.append({"client": client_id, "kind": kind, "value": value, "t": time.time()})
        self._refresh_status()

    def _record_action(self, kind: str, detail: str) -> None:
        self._record(-1, kind, detail)

    def _refresh_status(self) -> None:
        with self._lock:
            status = {
                "Participants connected": len(self.screens),
                "Screens": ", ".join(sorted(s.screen for s in self.screens.values())) or "-",
                "Answers logged": len(self.log),
                "Last": self.log[-1]["kind"] if self.log else "-",
            }
            consoles = list(self.consoles.values())
        for console in consoles:
            console.update_status(status)

    def show_consent_all(self) -> None:
        """Consent screen on every participant; the answer is logged."""
        for screen in self._participants():
            cid = screen.client.client_id
            screen.show_consent(
                DEMO_CONSENT,
                on_agree=lambda cid=cid: self._record(cid, "consent", True),
                on_decline=lambda cid=cid: self._record(cid, "consent", False),
            )
        self._refresh_status()

    def show_task_all(self) -> None:
        """Task view on every participant."""
        for screen in self._participants():
            screen.show_task(DEMO_GEOMETRY)
        self._refresh_status()

    def show_tlx_all(self) -> None:
        """NASA-TLX ratings on every participant; the ratings are logged."""
        for screen in self._participants():
            cid = screen.client.client_id
            screen.show_tlx(lambda ratings, cid=cid: self._record(cid, "tlx", ratings))
        self._refresh_status()

    def show_pairs_all(self) -> None:
        """The 15 pairwise comparisons, in a fresh random order per participant."""
        for screen in self._participants():
            cid = screen.client.client_id
            pairs = presentation_order(self._rng)
            screen.show_pairs(
                pairs, lambda choices, cid=cid: self._record(cid, "pairs", [tuple(c) for c in choices])
            )
        self._refresh_status()

    def start_break_all(self, minutes: str) -> None:
        """Break countdown of ``minutes`` (text from the console; default 5) on every participant."""
        try:
            seconds = max(1.0, 60 * float(minutes or 5))
        except ValueError:
            seconds = 300.0
        end = time.monotonic() + seconds

        def countdown() -> None:
            while not self._stop.is_set():
                left = end - time.monotonic()
                for screen in self._participants():
                    if screen.screen in ("break", "task", "waiting"):
                        screen.show_break(max(0.0, left))
                if left <= 0:
                    for screen in self._participants():
                        if screen.screen == "break":
                            screen.show_waiting("The break is over. The experimenter will continue.")
                    return
                self._stop.wait(min(1.0, left))

        threading.Thread(target=countdown, name="demo-break", daemon=True).start()

    def show_thanks_all(self) -> None:
        """Thank-you screen on every participant."""
        for screen in self._participants():
            screen.show_thanks()
        self._refresh_status()

    def download_log(self, client: viser.ClientHandle) -> None:
        """Send the logged answers to ``client`` as a JSON file."""
        with self._lock:
            payload = json.dumps(self.log, indent=1).encode("utf-8")
        client.send_file_download("demo_answers.json", payload)

    # -- motion and lifetime --------------------------------------------------------------
    def _motion(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(FRAME_S):
            if not self.moving:
                continue
            t = time.monotonic() - t0
            point = point_on_circle(t)
            plan = point_on_circle(t + 0.3)
            for screen in self._participants():
                if screen.screen == "task":
                    screen.update_task(point, True, True, plan)

    def stop(self) -> None:
        """Stop the motion thread and the server."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()


def main(argv: list[str] | None = None) -> None:
    """Run the demo until Ctrl-C."""
    parser = argparse.ArgumentParser(prog="python -m station.ui.demo_app", description=__doc__.split("\n")[0])
    parser.add_argument("--db", default="station-demo.sqlite", help="token is kept in <db>.token")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8080)
    args = parser.parse_args(argv)
    token = load_or_create_token(args.db)
    app = DemoApp(token, host=args.host, port=args.port)
    print(f"station UI demo at {app.url}  (operator token in {args.db}.token)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()


if __name__ == "__main__":
    main()
