"""One lane of the loop child (:mod:`station.loop.child`): a point's
:class:`~station.loop.core.StationCore` with the inputs that drive it, its part of each
step (:meth:`Lane.advance`, the hot path) and the transfer of its running trial to the
parent (samples in ``SampleChunk`` messages, then a ``TrialEnded``, of
:mod:`station.loop.messages`); and the small input wrappers a lane is built with. Runs in
the child only.
"""

from __future__ import annotations

import math
import time
from array import array
from typing import TYPE_CHECKING, Any, Callable

from station.loop.messages import SAMPLE_CHUNK, SampleChunk, TrialEnded
from station.loop.shared import SNAPSHOT_BODY, N_LAT, HandleField, LatencyField, SnapshotField
from station.vocabulary import Phase, TrialAbortReason

if TYPE_CHECKING:
    from station.loop.core import FinishedTrial, StationCore

_REACH, _DWELL = Phase.REACH.value, Phase.DWELL.value  # plain strings for the hot path
DEVICE_STALE = TrialAbortReason.DEVICE_STALE.value
DEVICE_OVER_LIMIT = TrialAbortReason.DEVICE_OVER_LIMIT.value
MISSED_DEADLINES = TrialAbortReason.MISSED_DEADLINES.value


class Lane:
    """One lane of the loop child: a StationCore (one point: plant, trial logic), the
    inputs that drive it (set by :meth:`LoopChild._apply_lanes
    <station.loop.child.LoopChild._apply_lanes>`), its snapshot array and the transfer of
    its running trial (samples in chunks, their step times, its tag).

    :meth:`advance` is the lane's part of a step (the hot path: what it needs is bound to
    attributes once), called by both ``LoopChild.step`` (one lane) and
    ``LoopChild.step_lanes`` (two)."""

    def __init__(self, index: int, core: StationCore, snap: Any, *, stamping: bool,
                 snapshot_every: int, dumps: Callable[[Any], memoryview],
                 phase_codes: dict[str, float]):
        self.index = index
        self.core = core
        self.snap = snap
        self.inputs: tuple[int, ...] = ()  # the input indices driving the lane
        self.tag_id = 0  # the parent's id of the armed trial's tag (0: none)
        self.overrun = False  # the running trial reached max_missed (set in _note_missed)
        # the lane's device inputs (its first one's record goes with each trial) and
        # their replies (bound publish_core); None: none
        self.device = self.device2 = None
        self.publish_reply = self.publish_reply2 = None
        # the device inputs behind the core's inputs 0 and 1 (None: not a device), whose
        # used_seq each recorded sample keeps (samples.device_seq, device2_seq), in seqs:
        # two per sample, -1 for none
        self.seq_src = self.seq_src2 = None
        self.seqs = array("q")
        # samples go to the parent in chunks while the trial runs: a whole trial's
        # samples in one message (~400 kB) would block in send() until the parent, busy
        # with the UI, read the pipe (measured: 3-20 ms stalls of the loop at every
        # trial's end). sent_list is the trial's sample list, sent_upto how many went.
        self.sent_list: list | None = None
        self.sent_upto = 0
        # the station clock at the step of each sample of sent_list (stamp_clock only):
        # one clock read per step, an array append per recorded sample
        self.stamping = stamping
        self.stamps = array("d")
        self.snapshot_every = snapshot_every
        self.dumps = dumps  # what Connection.send does; recv() reads it
        self.phase_codes = phase_codes
        self.put: Callable[[bytes | memoryview], None]  # the result writer's (set by run)

    def advance(self, now: float, n: int) -> FinishedTrial | None:
        """Step the lane's core; stream its trial's samples, reply to its devices, write
        its snapshot and send its trial if one ended (returned, else None)."""
        core = self.core
        done = core.step()
        if self.overrun:  # checked where deadlines are missed, not on every step
            self.overrun = False
            if done is None and core.mode == "trial":
                done = core.abort()  # the machine cannot keep the loop's time for this trial
                assert done is not None  # mode "trial"
                done.abort_reason = MISSED_DEADLINES
        device = self.device
        if device is not None:
            device2 = self.device2
            if done is None and (device.over_limit_exceeded or (
                    device2 is not None and device2.over_limit_exceeded)):
                # only forces over the limit came for longer than the stale limit
                done = core.abort()
                done.abort_reason = DEVICE_OVER_LIMIT
            elif done is None and (device.gap_exceeded or (
                    device2 is not None and device2.gap_exceeded)):
                # a device went silent in the reach phase for longer than max_gap_s
                done = core.abort()
                done.abort_reason = DEVICE_STALE
            if done is not None:
                done.device = device.trial_record
        if done is None:
            # after a finished trial: already the next trial's list
            samples: list[Any] = core.samples
            if samples is not self.sent_list:
                self.sent_list, self.sent_upto = samples, 0
                if self.stamping:
                    self.stamps = array("d")
                    self._stamp(samples, now)
                if device is not None:  # sample 0 (target onset): no force acted yet
                    self.seqs = array("q", (-1, -1) * len(samples))
            else:
                if self.stamping:
                    self._stamp(samples, now)
                if device is not None:
                    self._keep_seq(samples)
                if len(samples) - self.sent_upto >= SAMPLE_CHUNK:
                    self._send_chunk(samples)
        elif done.samples is self.sent_list:  # the trial's last sample
            if self.stamping:
                self._stamp(done.samples, now)
            if device is not None:
                self._keep_seq(done.samples)
        publish_reply = self.publish_reply
        if publish_reply is not None:
            publish_reply(core)
            if self.publish_reply2 is not None:
                self.publish_reply2(core)
        if n % self.snapshot_every == 0 or done is not None:
            self.write_snapshot(n)
        if done is not None:
            self.send_trial(done)
        return done

    def write_snapshot(self, n: int) -> None:
        """The point's state into shared memory (SnapshotField layout, SEQ last)."""
        core = self.core
        p, partner, logic = core.plant, core.partner, core.logic
        phase = core.phase
        plan = partner.plan if partner is not None and (phase == _REACH or phase == _DWELL) \
            else None
        snap = self.snap
        seq = snap[SnapshotField.SEQ] + 1.0
        snap[SnapshotField.SEQ] = -seq  # writing
        fhx, fhy = core.last_fh
        frx, fry = core.last_fr
        # WALL_S .. STEPS, in SnapshotField order
        snap[SNAPSHOT_BODY] = (
            time.monotonic(), p.x, p.y, p.vx, p.vy, self.phase_codes.get(phase, 0.0),
            logic.t if logic is not None else 0.0,
            plan.x if plan is not None else math.nan, plan.y if plan is not None else math.nan,
            fhx, fhy, frx, fry, float(self.tag_id if core.mode != "idle" else 0),
            float(n))
        snap[SnapshotField.SEQ] = seq

    def _stamp(self, samples: list, now: float) -> None:
        """Stamp the samples this step recorded (none or one)."""
        stamps = self.stamps
        while len(stamps) < len(samples):
            stamps.append(now)

    def _keep_seq(self, samples: list) -> None:
        """The packets behind the forces of the samples this step recorded (none or one)."""
        seqs = self.seqs
        a, b = self.seq_src, self.seq_src2
        while len(seqs) < 2 * len(samples):
            s1 = None if a is None else a.used_seq
            s2 = None if b is None else b.used_seq
            seqs.append(-1 if s1 is None else s1)
            seqs.append(-1 if s2 is None else s2)

    def _send_chunk(self, samples: list) -> None:
        upto = self.sent_upto
        end = upto + SAMPLE_CHUNK
        stamps = self.stamps[upto:end] if self.stamping else None
        seqs = self.seqs[2 * upto:2 * end] if self.device is not None else None
        self.put(self.dumps(SampleChunk(self.tag_id, samples[upto:end], stamps, self.index,
                                        seqs)))
        self.sent_upto = end

    def send_trial(self, done: FinishedTrial) -> None:
        """The finished trial (what its chunks did not carry) to the parent."""
        done.lane = self.index
        done.stamp_wall_end(time.time(), self.core.dt)
        n_samples = len(done.samples)
        if done.samples is self.sent_list:
            if self.stamping:
                # in transit an array (compact to pickle); the parent makes it a list
                done.clock_s = self.stamps[self.sent_upto:]  # type: ignore[assignment]
            if self.device is not None:
                done.device_seq = self.seqs[2 * self.sent_upto:]  # flat; paired by the parent
            done.samples = done.samples[self.sent_upto:]  # the rest went in chunks
        self.sent_list, self.sent_upto = None, 0
        self.put(self.dumps(TrialEnded(self.tag_id, done, n_samples)))
        self.tag_id = 0


def share_effort(drivers: list) -> None:
    """The simulated participants driving one point take their share of the effort: alone
    all of it; two simulated partners by strength (:func:`~station.model.participant.
    dyad_effort_shares`, as in `station simulate`); a simulated partner of a person half
    (the person's strength is unknown), so a coupled point is not pushed twice as hard."""
    simulated = [d for d in drivers if hasattr(d, "effort_share") and hasattr(d, "traits")]
    if not simulated:
        return
    shares: tuple[float, ...]
    if len(drivers) == 1:
        shares = (1.0,)
    elif len(simulated) == 2:
        from station.model.participant import dyad_effort_shares

        shares = dyad_effort_shares([d.traits.strength for d in simulated])
    else:
        shares = (0.5,)
    for d, share in zip(simulated, shares):
        d.effort_share = float(share)



class ForceRecorder:
    """An input whose last force is kept (``last_force``, as a device input keeps its
    own): the partner of a device on a coupled lane, for the device's version-3 reply.
    Only on such a lane: it adds a call to each step of the input it wraps."""

    def __init__(self, inner):
        self.inner = inner
        self.last_force = (0.0, 0.0)

    def force(self, t, dt, phase, x, y, vx, vy):
        f = self.last_force = self.inner.force(t, dt, phase, x, y, vx, vy)
        return f

    def begin_trial(self, *args) -> None:
        self.inner.begin_trial(*args)

    def end_trial(self) -> None:
        self.inner.end_trial()

    def __getattr__(self, name):  # set_rest, where the input has it (hasattr works)
        return getattr(self.inner, name)


class SharedDragInput:
    """BrowserDragInput whose handle target comes from shared memory (child side)."""

    def __init__(self, handle, lat):
        from station.loop.drag import BrowserDragInput

        self._inner = BrowserDragInput()
        self._h, self._lat = handle, lat
        self._seen_t = None

    def begin_trial(self, *args) -> None:
        pass

    def end_trial(self) -> None:
        pass

    def force(self, t, dt, phase, x, y, vx, vy):
        h = self._h
        arrived = h[HandleField.ARRIVED_S]
        if arrived >= 0 and arrived != self._seen_t:
            self._seen_t = arrived
            self._inner.set_handle(h[HandleField.X], h[HandleField.Y], arrived)
            lat = self._lat
            n = int(lat[LatencyField.COUNT])
            lat[LatencyField.RING + n % N_LAT] = time.monotonic() - arrived
            lat[LatencyField.COUNT] = n + 1
        return self._inner.force(t, dt, phase, x, y, vx, vy)



