"""The data dictionary: type, unit and meaning of every column of every table.

The exporters write it next to the data (``data_dictionary.csv`` and ``.md``) and
``docs/data_dictionary.md`` is generated from :func:`render_markdown` (``python -m station.docs``). A test checks that it matches the schema column for column.
Units: SI; ``-`` dimensionless; ``bit`` for Fitts' index of difficulty; time stamps are
ISO-8601 UTC text with milliseconds; "s from target onset" is relative time within a trial.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

from station.vocabulary import (
    BLOCK_KINDS,
    CLOCK_READING_REASONS,
    SESSION_STATUSES,
    TLX_SCALES,
    TRIAL_ABORT_REASONS,
    TRIAL_OUTCOMES,
    SESSION_PURPOSES,
    ConsentMethod,
    InputSource,
)


class Column(NamedTuple):
    """One documented column."""

    table: str
    name: str
    type: str
    unit: str
    meaning: str


TIME = "ISO-8601 UTC"
_I, _R, _T = "INTEGER", "REAL", "TEXT"

TABLE_MEANINGS: dict[str, str] = {
    "meta": "Facts about this database file (one row per key).",
    "migrations": "Schema migrations applied to this file, in order.",
    "participants": "Pseudonymous participants (no names or contact data are ever stored).",
    "sessions": "One run of a protocol with one participant (or a pair in a dyad).",
    "consents": "Every consent form shown and the answer given.",
    "blocks": "Blocks of trials of a session, in presentation order.",
    "fits": "OA model parameters identified from a participant's individual block.",
    "trials": "Every finished trial, exactly once (unique per block and ordinal).",
    "samples": "The 1 kHz record of each trial (rows in time order per trial).",
    "tlx": "NASA-TLX ratings given after a block.",
    "tlx_pairs": "Every NASA-TLX pairwise comparison choice (15 per form).",
    "events": "Audit trail: every operator action and session state change.",
    "clock_readings": "The station clock, the Lab Streaming Layer clock and the Unix clock "
                      "read side by side at session start and at every block start (to align "
                      "samples with an XDF recording; docs/lsl.md).",
    "synthetic_truth": "True generator parameters of each simulated participant (none for "
                       "real participants; left out of anonymized exports).",
}


def _table(table: str, rows: Iterable[tuple[str, str, str, str]]) -> list[Column]:
    return [Column(table, *row) for row in rows]


def _ratings() -> list[tuple[str, str, str, str]]:
    anchors = {"performance": " (0 = good, 100 = poor; not reversed)"}
    return [(s, _I, "-", f"TLX {s} rating, 0..100 in steps of 5{anchors.get(s, ' (0 = low, 100 = high)')}")
            for s in TLX_SCALES]


COLUMNS: tuple[Column, ...] = tuple(
    _table("meta", [
        ("key", _T, "", "name of the fact: station_id, created_at, created_by"),
        ("value", _T, "", "station_id: random UUID made when the file was created (tells whether "
         "two files come from the same station); created_at: creation time (ISO-8601 UTC); "
         "created_by: station version that created the file"),
    ])
    + _table("migrations", [
        ("version", _I, "-", "schema version reached by this migration (PRAGMA user_version)"),
        ("name", _T, "", "name of the migration"),
        ("applied_at", _T, TIME, "when it was applied to this file"),
    ])
    + _table("participants", [
        ("id", _I, "-", "participant id"),
        ("code", _T, "", "pseudonymous participant code given by the operator (replaced by "
         "P001, P002, ... in anonymized exports)"),
        ("synthetic", _I, "0/1", "1 if the participant is simulated (station simulate, tests)"),
        ("created_at", _T, TIME, "when the participant was registered"),
    ])
    + _table("sessions", [
        ("id", _I, "-", "session id"),
        ("participant_id", _I, "-", "participants.id of the (first) participant"),
        ("second_participant_id", _I, "-", "participants.id of the second participant of a "
         "human dyad; null otherwise"),
        ("protocol_name", _T, "", "name of the protocol run (e.g. hrc_obstacle, dyad_obstacle)"),
        ("protocol_sha256", _T, "hex", "SHA-256 of the protocol as run (identifies its exact version)"),
        ("protocol_text", _T, "TOML", "the full protocol file as run (left out of anonymized exports)"),
        ("block_order", _T, "JSON", "JSON list of the block kinds in presentation order"),
        ("seed", _I, "-", "random seed of the session (trial shuffling, simulation)"),
        ("status", _T, "", "session state: " + ", ".join(SESSION_STATUSES)),
        ("input_source", _T, "", "who moved the participant's handle: "
         + "; ".join(f"{s.value} ({s.description})" for s in InputSource)),
        ("synthetic", _I, "0/1", "1 if the session was run by a simulated participant"),
        ("started_at", _T, TIME, "when the session was registered"),
        ("ended_at", _T, TIME, "when the session ended (completed, declined or aborted); null while open"),
        ("purpose", _T, "", "why the session was run, chosen at registration: "
         + ", ".join(SESSION_PURPOSES) + " (only study sessions count in the study's results "
         "by default; sessions stored before this column existed are study)"),
    ])
    + _table("consents", [
        ("id", _I, "-", "consent record id"),
        ("session_id", _I, "-", "sessions.id"),
        ("participant_id", _I, "-", "participants.id of the person who answered"),
        ("consent_version", _T, "", "version label of the consent form"),
        ("consent_text", _T, "", "full text shown (left out of anonymized exports)"),
        ("text_sha256", _T, "hex", "SHA-256 of consent_text (UTF-8), kept in anonymized exports"),
        ("agreed", _I, "0/1", "1 if the participant agreed, 0 if declined"),
        ("at", _T, TIME, "when the answer was given"),
        ("method", _T, "", "how the answer was given: " + "; ".join(
            f"{m.value} ({m.description})" for m in ConsentMethod)),
        ("confirmed_by", _T, "", "paper: who recorded the signed form (the operator's user "
         "name on the station's computer, confirmed with station ctl consent --on-paper); "
         "null for screen"),
    ])
    + _table("blocks", [
        ("id", _I, "-", "block id"),
        ("session_id", _I, "-", "sessions.id"),
        ("ordinal", _I, "-", "position of the block in its session (unique per session)"),
        ("kind", _T, "", "block kind: " + ", ".join(BLOCK_KINDS)),
        ("leader_coefficient", _R, "-", "K_l of the robot partner, as the protocol set it "
         "(default 0.75 follower, 1.0 equal, 1.25 leader); null without a robot partner"),
        ("n_trials_planned", _I, "-", "number of trials the protocol plans for the block"),
        ("obstacles", _I, "0/1", "1 if the line obstacle is shown and live"),
        ("show_partner_plan", _I, "0/1", "1 if the partner's planned path is displayed to the participant"),
        ("fit_id", _I, "-", "fits.id of the OA parameters that drive the partner; null without one"),
        ("status", _T, "", "block state: pending, running, paused, completed, aborted"),
        ("started_at", _T, TIME, "when the block first started running; null if never"),
        ("ended_at", _T, TIME, "when the block was completed or aborted; null while open"),
        ("participant_id", _I, "-", "participants.id of the participant who does this block "
         "alone in a two-participant session (each does the individual block alone, at the "
         "same time or in turn: the protocol's individual_mode); "
         "null: the session's participant, or both in a dyad block"),
    ])
    + _table("fits", [
        ("id", _I, "-", "fit id"),
        ("session_id", _I, "-", "sessions.id"),
        ("source_block_id", _I, "-", "blocks.id of the block whose trials were fitted"),
        ("params", _T, "JSON", "JSON object of the fitted OA parameters (SI units)"),
        ("rmse_m", _R, "m", "root-mean-square position error of the fitted model over the "
         "fitted trials; null if not computed"),
        ("n_trials", _I, "-", "number of trials used by the fit"),
        ("fit_seconds", _R, "s", "wall time the optimisation took"),
        ("accepted", _I, "0/1", "operator decision: 1 accepted, 0 rejected, null undecided"),
        ("detail", _T, "JSON", "JSON object with optimiser details (bounds, iterations, per-trial "
         "errors); estimates: per fitted quantity value, se, ci95_low, ci95_high (95 % "
         "interval), se_bootstrap, se_sandwich, pinned_down; uncertainty: the interval's "
         "method (docs/fit.md)"),
        ("created_at", _T, TIME, "when the fit was stored"),
    ])
    + _table("trials", [
        ("id", _I, "-", "trial id"),
        ("block_id", _I, "-", "blocks.id"),
        ("ordinal", _I, "-", "position of the trial in its block (unique per block)"),
        ("condition_index", _I, "-", "index of the target condition (distance x width) in the protocol"),
        ("repeat_of_ordinal", _I, "-", "ordinal of the earlier trial of this block that this "
         "one repeats; null if not a repeat"),
        ("target_distance_m", _R, "m", "distance from the start dot to the target centre"),
        ("target_width_m", _R, "m", "target width (disc diameter), Fitts' W"),
        ("target_x", _R, "m", "target centre, x in the task plane"),
        ("target_y", _R, "m", "target centre, y in the task plane"),
        ("start_x", _R, "m", "start dot, x in the task plane"),
        ("start_y", _R, "m", "start dot, y in the task plane"),
        ("obstacle_ax", _R, "m", "obstacle segment end a, x; null in trials without obstacle"),
        ("obstacle_ay", _R, "m", "obstacle segment end a, y; null in trials without obstacle"),
        ("obstacle_bx", _R, "m", "obstacle segment end b, x; null in trials without obstacle"),
        ("obstacle_by", _R, "m", "obstacle segment end b, y; null in trials without obstacle"),
        ("index_of_difficulty", _R, "bit", "Fitts' ID = log2(distance / width + 1) (Shannon)"),
        ("outcome", _T, "", "trial outcome: " + ", ".join(TRIAL_OUTCOMES)),
        ("onset_s", _R, "s", "movement onset (first sample faster than timing.onset_speed_m_per_s), "
         "s from target onset; null if no movement"),
        ("target_entry_s", _R, "s", "first entry into the target, s from target onset; null if never"),
        ("movement_time_s", _R, "s", "Fitts movement time MT: target onset to the start of the "
         "successful dwell (the last entry before the dwell completed); null unless outcome is "
         "success. Onset-based MT is movement_time_s - onset_s"),
        ("side_passed", _I, "-", "side the point passed the obstacle: +1 left, -1 right of the "
         "start-to-target direction; null if it did not pass"),
        ("min_clearance_m", _R, "m", "smallest distance between the point's centre and the obstacle "
         "segment during reach and dwell (a collision when <= task.point_radius_m); null without "
         "obstacle"),
        ("missed_deadlines", _I, "-", "control-loop deadlines skipped during this trial (the loop "
         "never catches up: each skipped period is counted here instead)"),
        ("n_samples", _I, "-", "number of rows of this trial in samples"),
        ("duration_s", _R, "s", "length of the trial record, s from target onset to its end"),
        ("started_at", _T, TIME, "wall-clock time of target onset"),
        ("ended_at", _T, TIME, "wall-clock time the trial ended"),
        ("onset_clock_s", _R, "s", "station clock (the loop's monotonic clock) at the step that "
         "recorded sample 0 (target onset), = samples.clock_s of sample 0. Null where the loop "
         "does not stamp its steps (station simulate without --realtime)"),
        ("device_stale_s", _R, "s", "time the external device's stream was stale (no valid "
         "packet for 50 ms; F_h = 0) during the reach phase; null without a device"),
        ("device_longest_gap_s", _R, "s", "longest time without a valid packet from the device "
         "during the reach phase (from target onset at the earliest); null without a device"),
        ("device_received", _I, "-", "valid device packets accepted during the trial; null "
         "without a device"),
        ("device_malformed", _I, "-", "malformed device packets (any slot) received during the "
         "trial; null without a device"),
        ("device_out_of_order", _I, "-", "device packets of the trial's slot dropped as out of "
         "order during the trial; null without a device"),
        ("device_foreign", _I, "-", "packets for the trial's slot from another sender than the "
         "device bound to it, during the trial (never obeyed); null without a device"),
        ("device_over_limit", _I, "-", "well-formed packets of the trial's slot whose force "
         "(position) was over --device-max-force (--device-max-position) during the trial, "
         "never obeyed and not counted malformed; null without a device and before schema "
         "version 8"),
        ("abort_reason", _T, "", "why an aborted trial was aborted: " + ", ".join(TRIAL_ABORT_REASONS)
         + " (device_stale: the device stream had a gap longer than device.max_gap_s in the "
         "reach; device_over_limit: the device sent only forces over --device-max-force, "
         "none usable, for longer than the stale limit in the reach or dwell); null for "
         "other outcomes and for trials stored before schema version 7"),
    ])
    + _table("samples", [
        ("trial_id", _I, "-", "trials.id"),
        ("t", _R, "s", "time from target onset"),
        ("phase", _T, "", "trial phase: reach, dwell, return (the obstacle is live in reach and dwell)"),
        ("x", _R, "m", "position of the controlled point, x"),
        ("y", _R, "m", "position of the controlled point, y"),
        ("vx", _R, "m/s", "velocity of the controlled point, x"),
        ("vy", _R, "m/s", "velocity of the controlled point, y"),
        ("fhx", _R, "N", "force of the (first) participant, x"),
        ("fhy", _R, "N", "force of the (first) participant, y"),
        ("frx", _R, "N", "force of the robot partner, x (0 without partner)"),
        ("fry", _R, "N", "force of the robot partner, y (0 without partner)"),
        ("ref_x", _R, "m", "partner's planned position p_t, x; null without partner"),
        ("ref_y", _R, "m", "partner's planned position p_t, y; null without partner"),
        ("fh2x", _R, "N", "force of the second participant of a dyad, x; null otherwise"),
        ("fh2y", _R, "N", "force of the second participant of a dyad, y; null otherwise"),
        ("clock_s", _R, "s", "station clock (the loop's monotonic clock) at the step that "
         "recorded the sample; with clock_readings it maps to LSL and Unix time. Null where "
         "the loop does not stamp its steps (station simulate without --realtime)"),
        ("device_seq", _I, "-", "sequence number of the external device packet whose force "
         "is fhx/fhy (the newest valid packet read by that step; docs/udp.md); null for other "
         "inputs, while the stream is stale (F_h = 0), at t = 0 and in samples stored before "
         "schema version 8"),
        ("device2_seq", _I, "-", "the same for fh2x/fh2y (the second participant of a dyad "
         "on a device); null otherwise"),
    ])
    + _table("tlx", [
        ("id", _I, "-", "TLX form id"),
        ("session_id", _I, "-", "sessions.id"),
        ("block_id", _I, "-", "blocks.id of the block rated"),
        ("participant_id", _I, "-", "participants.id of the rater"),
        *_ratings(),
        ("raw_score", _R, "-", "raw TLX: mean of the six ratings (0..100)"),
        ("weighted_score", _R, "-", "weighted TLX: sum(weight_i x rating_i) / 15 with the "
         "pairwise weights; null if the comparisons were not made"),
        ("submitted_at", _T, TIME, "when the form was submitted"),
    ])
    + _table("tlx_pairs", [
        ("id", _I, "-", "choice id"),
        ("session_id", _I, "-", "sessions.id"),
        ("participant_id", _I, "-", "participants.id of the rater"),
        ("block_id", _I, "-", "blocks.id after which the pairs were shown; null if once per session"),
        ("presented_index", _I, "-", "position of the pair in the order shown"),
        ("scale_a", _T, "", "first scale of the pair (as shown)"),
        ("scale_b", _T, "", "second scale of the pair"),
        ("chosen", _T, "", "the scale chosen as the larger contributor to workload"),
        ("at", _T, TIME, "when the choice was made"),
    ])
    + _table("events", [
        ("id", _I, "-", "event id (order of the audit trail)"),
        ("session_id", _I, "-", "sessions.id; null for station-level events"),
        ("at", _T, TIME, "when it happened"),
        ("kind", _T, "", "what happened (e.g. session_started, paused, resumed, interrupted; "
         "device_stale_started / device_stale_ended: episodes of the device stream "
         "without packets as polled ten times a second (detail.episodes counts them), "
         "with start, end and duration on the station clock where known)"),
        ("detail", _T, "JSON", "JSON object with the event's details"),
    ])
    + _table("clock_readings", [
        ("id", _I, "-", "reading id"),
        ("session_id", _I, "-", "sessions.id"),
        ("block_id", _I, "-", "blocks.id of the block that started; null at session start"),
        ("reason", _T, "", "when it was read: " + ", ".join(CLOCK_READING_REASONS)),
        ("station_clock_s", _R, "s", "station clock (monotonic, as trials.onset_clock_s)"),
        ("lsl_clock_s", _R, "s", "LSL clock (pylsl.local_clock()) at the same moment; null "
         "without pylsl. lsl_clock_s - station_clock_s maps station to LSL times (0 on Linux)"),
        ("unix_s", _R, "s", "Unix wall clock (time.time()) at the same moment"),
        ("uncertainty_s", _R, "s", "span of the two station-clock reads bracketing the others"),
        ("at", _T, TIME, "when it was read"),
    ])
    + _table("synthetic_truth", [
        ("participant_id", _I, "-", "participants.id of a simulated participant"),
        ("generator", _T, "", "the generator that drew the parameters (module and version)"),
        ("params", _T, "JSON", "JSON object of the true parameters: oa.* the OA model (SI "
         "units, as in fits.params), the rest the interaction mechanisms "
         "(station.model.participant.ParticipantTraits)"),
        ("created_at", _T, TIME, "when the row was stored"),
    ])
)


def columns_of(table: str) -> list[Column]:
    """The documented columns of ``table`` in schema order."""
    return [c for c in COLUMNS if c.table == table]


def render_markdown(tables: Iterable[str] | None = None, exclude: Iterable[tuple[str, str]] = (),
                    *, anonymized: bool | None = None, keep_dates: bool = False,
                    columns: dict[str, list[Column]] | None = None) -> str:
    """The dictionary as Markdown: one section and table per database table.

    ``exclude`` lists ``(table, column)`` pairs to leave out (anonymized exports).
    ``anonymized`` None (the documentation): a last column says what ``station export
    --anonymize`` does to each column; True (an anonymized export's own dictionary, with
    its ``columns`` as written): what it did; False: no such column.
    """
    from station.store.anonymize import treatment

    skip = set(exclude)
    wanted = list(tables) if tables is not None else list(TABLE_MEANINGS)
    last = {None: "with `--anonymize`", True: "anonymized", False: None}[anonymized]
    lines: list[str] = []
    for table in wanted:
        head = "| column | type | unit | meaning |" + (f" {last} |" if last else "")
        lines += [f"### `{table}`", "", TABLE_MEANINGS[table], "", head,
                  "|---|---|---|---|" + ("---|" if last else "")]
        units = {c.name: c.unit for c in columns_of(table)}
        shown = columns[table] if columns is not None and table in columns else \
            columns_of(table)
        for col in shown:
            if (table, col.name) not in skip:
                meaning = col.meaning.replace("|", "\\|")
                line = f"| `{col.name}` | {col.type} | {col.unit} | {meaning} |"
                if last:
                    line += f" {treatment(table, col.name, units[col.name], keep_dates=keep_dates)} |"
                lines.append(line)
        lines.append("")
    return "\n".join(lines)
