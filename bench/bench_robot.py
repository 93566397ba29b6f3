"""Robot and device-input benchmarks: IK solve time, UDP input-to-state latency, UDP rate.

Run ``python bench/bench_robot.py [--quick]``. ``run(quick)`` returns rows
``{"benchmark", "value", "unit", "target", "note"}`` for ``station bench``.

* ``ik_solve``: one arm follows simulated trials (all 9 conditions, 1 kHz samples taken at
  60 Hz) through :class:`station.robot.ArmTracker`; every ``solve`` is timed.
* ``udp_latency``: the example client (``examples/udp_device_client.py``, a separate
  process) sends force packets at 1 kHz; in this process a 1 kHz deadline loop (sleep,
  then spin; switch interval lowered as the real runner does) reads the socket at the
  start of each step, as the station's loop process does (``receiver="poll"``), steps a
  :class:`~station.loop.core.StationCore` fed by :class:`~station.loop.udp_input.UdpForceInput`
  and replies with the state after the step that used the packet. One-way = station time
  of the reply - device send time (one host, one monotonic clock); round trip on the
  client's clock.
* ``udp_rate``: bursts at 1, 2, 5 and 10 kHz from the client process; a rate is held when
  every packet sent was received and accepted.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from station.loop.core import StationCore, TrialSetup  # noqa: E402
from station.loop.udp_input import UdpForceInput  # noqa: E402
from station.model.geometry import default_conditions  # noqa: E402
from station.model.participant import SimulatedParticipant, draw_population  # noqa: E402
from station.model.plant import PointMass  # noqa: E402
from station.model.trial import TrialRules  # noqa: E402
from station.robot import ArmTracker, DualArmTracker  # noqa: E402

CLIENT = ROOT / "examples" / "udp_device_client.py"
RATES_HZ = (1000, 2000, 5000, 10000)


def _row(benchmark, value, unit, target, note=""):
    return {"benchmark": benchmark, "value": value, "unit": unit, "target": target, "note": note}


def _trial_frames(n_people: int, fps: float = 60.0):
    """Task-plane points at ``fps`` of simulated trials (every default condition)."""
    out = []
    for i, traits in enumerate(draw_population(n_people, seed=3)):
        for g in default_conditions(start_xy=(0.0, -0.12)):
            plant = PointMass(2.0, 8.0)
            plant.place(g.start_x, g.start_y)
            core = StationCore(plant, 1e-3, [SimulatedParticipant(traits, seed=i)])
            core.arm(TrialSetup(g, TrialRules()))
            done = None
            while done is None:
                done = core.step()
            s = np.array([(r[0], r[2], r[3]) for r in done.samples])
            idx = np.searchsorted(s[:, 0], np.arange(0.0, s[-1, 0], 1.0 / fps))
            out.append(s[idx, 1:])
    return out


def bench_ik(quick: bool) -> list[dict]:
    trials = _trial_frames(1 if quick else 3)
    times, lags, iters, saturated = [], [], [], 0
    for xy in trials:
        arm = ArmTracker(1.0 / 60.0)
        for x, y in xy:
            t0 = time.perf_counter()
            r = arm.update(x, y)
            times.append(time.perf_counter() - t0)
            lags.append(r.position_error_m)
            iters.append(r.iterations)
            saturated += r.saturated
    dual = DualArmTracker()
    dual_times = []
    for x, y in trials[-1]:
        t0 = time.perf_counter()
        dual.update((x, y))
        dual.configuration()
        dual_times.append(time.perf_counter() - t0)
    us = np.array(times) * 1e6
    n = len(times)
    return [
        _row("ik_solve_median", round(float(np.median(us)), 1), "us", "<= 1000",
             f"one arm, {n} solves at 60 Hz over {len(trials)} simulated trials, "
             f"mean {np.mean(iters):.2f} iterations"),
        _row("ik_solve_p99", round(float(np.percentile(us, 99)), 1), "us", "<= 1000",
             f"max {us.max():.0f} us"),
        _row("ik_dual_update_median", round(float(np.median(dual_times) * 1e6), 1), "us",
             "<= 2000", "both arms + the 14-joint configuration, one display frame"),
        _row("ik_tracking_lag_p99", round(float(np.percentile(lags, 99) * 1000), 2), "mm", "",
             f"median {np.median(lags) * 1000:.4f} mm, max {max(lags) * 1000:.1f} mm; "
             f"{100 * saturated / n:.1f} % of frames speed-limited (fast 25 cm reaches)"),
    ]


class _Loop:
    """1 kHz deadline loop in a thread: the socket read (a polled link), core.step(), then
    the UDP state reply."""

    def __init__(self, inp: UdpForceInput, rate_hz: float = 1000.0):
        self.inp = inp
        self.core = StationCore(PointMass(2.0, 8.0), 1.0 / rate_hz, [inp])
        self.period = 1.0 / rate_hz
        self.stop = threading.Event()
        self.steps = 0
        self.poll = inp.link.poll if inp.link.receiver == "poll" else None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t0 = time.perf_counter()
        k = 0
        while not self.stop.is_set():
            deadline = t0 + k * self.period
            while True:
                now = time.perf_counter()
                if now >= deadline:
                    break
                time.sleep(deadline - now - 0.0004 if deadline - now > 0.0006 else 0)
            if now - deadline > self.period:  # fell behind (stall): re-anchor
                t0, k = now, 0
            if self.poll is not None:
                self.poll()
            self.core.step()
            self.inp.publish_core(self.core)
            self.steps += 1
            k += 1

    def __enter__(self):
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0002)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=2.0)
        sys.setswitchinterval(self._switch)


def _client(port: int, rate_hz: float, duration_s: float) -> dict:
    out = subprocess.run(
        [sys.executable, str(CLIENT), "--port", str(port), "--rate", str(rate_hz),
         "--duration", str(duration_s), "--fx", "1.0", "--json"],
        capture_output=True, text=True, timeout=60 + 2 * duration_s, check=True)
    return json.loads(out.stdout)


def bench_udp_latency(quick: bool) -> list[dict]:
    duration = 0.5 if quick else 3.0
    inp = UdpForceInput(port=0, stale_after_s=0.05, receiver="poll")
    try:
        with _Loop(inp):
            s = _client(inp.port, 1000.0, duration)
    finally:
        inp.close()
    one_way = s["one_way_ms_median"]
    return [
        _row("udp_input_to_state_median", round(one_way, 3), "ms", "<= 2",
             "one-way: device send -> station reply after the 1 kHz step that used it "
             "(one host, one clock); includes the wait for the next step"),
        _row("udp_round_trip_median", round(s["rtt_ms_median"], 3), "ms", "<= 4",
             f"p99 {s['rtt_ms_p99']:.3f} ms; {s['replies']} replies to {s['sent']} packets "
             "(one reply per step at most); the client reads replies after each send, "
             "which adds up to 1 ms"),
    ]


def bench_udp_rate(quick: bool) -> list[dict]:
    duration = 0.2 if quick else 1.0
    rows, best, clean = [], 0, True
    for rate in RATES_HZ:
        inp = UdpForceInput(port=0, stale_after_s=0.05, receiver="poll")
        try:
            with _Loop(inp):
                s = _client(inp.port, rate, duration)
                time.sleep(0.05)
                st = inp.status()
        finally:
            inp.close()
        lost = s["sent"] + s.get("probe_packets", 0) - st["received"]
        clean = clean and lost == 0 and st["malformed"] == 0 and st["out_of_order"] == 0
        if clean:  # the best rate ends the run of loss-free rates from the lowest one
            best = rate
        rows.append(_row(f"udp_loss_at_{rate // 1000}khz", lost, "packets", "<= 0",
                         f"sent {s['sent']} in {s['elapsed_s']:.2f} s (achieved "
                         f"{s['send_rate_hz']:.0f} Hz), received {st['received']}"))
    rows.insert(0, _row("udp_max_rate_without_loss", best, "Hz", ">= 1000",
                        f"bursts of {duration} s at {', '.join(str(r) for r in RATES_HZ)} Hz"))
    return rows


def run(quick: bool = False) -> list[dict]:
    return bench_ik(quick) + bench_udp_latency(quick) + bench_udp_rate(quick)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    for row in run(args.quick):
        value = row["value"]
        text = f"{value:.3f}" if isinstance(value, float) and not math.isnan(value) else value
        print(f"{row['benchmark']:<28} {text:>10} {row['unit']:<8} target {row['target']:<8} "
              f"{row['note']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
