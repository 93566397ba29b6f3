"""What the view is built from while a session is open: the store reads and the live
session's own state (:func:`session_facts`), and the fit the operator decides on.

Pure reads: nothing here changes the store or the session.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from station.model.oa import rollout
from station.model.fit_input import fit_usable, observed_trials
from station.session.engine import SessionEngine
from station.session.lanes import lane_of_slot
from station.session.view import (
    SLOT_LETTERS, FitProgress, FitView, SessionFacts, SlotView, participant_screen,
    robot_model_view, slot_screen, slot_waiting_text)
from station.store.db import Store
from station.store.rows import Block, Fit
from station.vocabulary import ROBOT_KINDS, BlockKind, BlockStatus, SessionStatus

if TYPE_CHECKING:
    from station.session.live import LiveSession

PLAN_PATH_ROLLOUT_S = 2.5
"""How long the robot's planned path is simulated for the participant's screen [s]."""
PLAN_PATH_EVERY = 20
"""Every how many rollout steps the planned path keeps a point (enough for a smooth line)."""


@dataclass
class FactsCache:
    """The robot's planned path of the armed trial, computed once per trial."""

    plan_for: object = None  # the setup whose planned path is cached
    plan_path: list[tuple[float, float]] | None = None


def session_facts(live: LiveSession) -> SessionFacts:
    """The store reads and the live session's state :func:`build_view` needs."""
    e, store, forms = live.engine, live.store, live.forms
    row = store.get_session(e.session_id)
    current = e.current_block()
    setup = live.current_setup
    code = store.get_participant(e.participant_id).code
    tlx_due = e.tlx_missing() is not None
    return SessionFacts(
        session_id=e.session_id, code=code,
        protocol_name=e.protocol_name, status=row.status,
        block_order=list(row.block_order), consent_text=e.consent_text(),
        blocks=e.blocks(), current_block=current,
        current_n_total=0 if current is None else len(e.trial_queue(current)),
        current_outcomes={} if current is None else store.outcome_counts(current.id),
        setup=setup, plan_path=planned_path(live.facts_cache, setup, current),
        tlx_due=tlx_due, pair_order=forms.pair_order,
        ratings_given=forms.ratings is not None, break_ends_at=live.break_ends_at,
        fit=live.fit_view, last_trial=live.last_trial, paused=live.paused,
        pause_reason=live.pause_reason, fit_progress=fit_progress(store, e),
        get_ready_s=e.protocol.timing.get_ready_s if live.screens.get_ready_due else None,
        get_ready_ends_at=live.screens.get_ready_ends_at, tlx_enabled=e.protocol.tlx.enabled,
        get_ready_pages=live.screens.get_ready_pages(),
        ratings=None if forms.ratings is None else dict(forms.ratings),
        tlx_draft=forms.draft_of(e.participant_id),
        robot_model=robot_model_view(current, None if current is None else
                                     e.robot_model_for(current), code,
                                     accepted_fit_id(store, e, current)),
        purpose=row.purpose or "study",
        slots=slot_views(live, row.status, e.tlx_missing() is not None),
        page=None if live.dyad else live.pages.get(0),
        robot_blocks=e.protocol.has_robot_blocks, paused_for=live.paused_for)


def slot_views(live: LiveSession, status: str, tlx_due: bool) -> tuple[SlotView, ...]:
    """The two participants of a two-participant session (empty with one)."""
    e, store, forms = live.engine, live.store, live.forms
    if not live.dyad:
        return ()
    answers = e.consent_answers()
    due = {pid for _, pid in e.tlx_due()} if tlx_due else set()
    running = status in (SessionStatus.RUNNING, SessionStatus.PAUSED)
    lanes = live.lanes if running else []
    out = []
    for slot, pid in enumerate(e.participant_ids):
        lane = lane_of_slot(lanes, slot)
        other = lane_of_slot(lanes, 1 - slot)
        n_done = n_total = 0
        block: Block | None = None
        outcomes: Mapping[str, int] = {}
        if lane is not None:
            block = store.get_block(lane.block_id)
            n_total = len(e.trial_queue(block))
            outcomes = store.outcome_counts(lane.block_id)
            n_done = sum(outcomes.values())
        consent = answers.get(pid)
        letter, partner = SLOT_LETTERS[slot], SLOT_LETTERS[1 - slot]
        # each participant's own NASA-TLX (and pairs) in the break
        shared = participant_screen(status, tlx_due=pid in due,
                                    ratings_given=slot in forms.slot_ratings,
                                    break_running=live.break_ends_at is not None)
        order = forms.slot_pair_orders.get(slot)
        held = forms.slot_ratings.get(slot)
        out.append(SlotView(
            slot=slot, letter=letter, code=store.get_participant(pid).code,
            input_source=live.slot_inputs[slot], page=live.pages.get(slot),
            consent=consent, lane=None if lane is None else lane.index,
            setup=None if lane is None else lane.setup, n_done=n_done, n_total=n_total,
            screen=slot_screen(status, consent=consent, in_block=lane is not None,
                               shared=shared),
            waiting_text=slot_waiting_text(
                status, letter, partner, consent=consent, in_block=lane is not None,
                other_in_block=other is not None,
                other_tlx_due=e.participant_ids[1 - slot] in due,
                other_page_lost=live.paused_for == partner and 1 - slot not in live.pages),
            tlx_due=pid in due,
            pairs=None if order is None else tuple(tuple(x) for x in order),
            ratings=None if held is None else tuple((k, int(v)) for k, v in held.items()),
            tlx_draft=tuple((forms.draft_of(pid) or {}).items()),
            block_ordinal=None if block is None else block.ordinal,
            outcomes=dict(outcomes), last_trial=live.slot_last_trials.get(slot)))
    return tuple(out)


def accepted_fit_id(store: Store, engine: SessionEngine,
                    block: Block | None) -> int | None:
    """The session's accepted fit while ``block`` is a robot block (else None)."""
    if block is None or block.fit_id or block.kind not in ROBOT_KINDS:
        return None
    row = store.latest_fit(engine.session_id, accepted_only=True)
    return None if row is None else int(row.id)


def fit_progress(store: Store, engine: SessionEngine) -> FitProgress | None:
    """Successes the fit needs and has, while the robot blocks wait for a fit."""
    e = engine
    if not e.protocol.has_robot_blocks or \
            store.latest_fit(e.session_id, accepted_only=True) is not None:
        return None
    need = e.protocol.fit.min_successful_trials
    # the individual blocks so far, the running one included (its successes count too)
    have = sum(1 for b in e.blocks() if b.kind == BlockKind.INDIVIDUAL
               and b.status != BlockStatus.ABORTED
               for t in store.trials_of(b.id) if fit_usable(t))
    return FitProgress(have=have, need=need, short=e.fit_shortfall() is not None)


def planned_path(cache: FactsCache, setup: Any,
                 current: Block | None) -> list[tuple[float, float]] | None:
    """The robot's planned path for the trial (block option show_partner_plan), computed
    once per armed trial."""
    if setup is None or current is None or not current.show_partner_plan or \
            setup.partner_params is None:
        return None
    if cache.plan_for is not setup:
        _, xs, ys, _, _ = rollout(setup.partner_params, setup.geom, PLAN_PATH_ROLLOUT_S,
                                  point_radius_m=setup.rules.point_radius_m)
        cache.plan_for = setup
        cache.plan_path = list(zip(xs[::PLAN_PATH_EVERY], ys[::PLAN_PATH_EVERY]))
    return cache.plan_path


def fit_view_of(store: Store, engine: SessionEngine, row: Fit) -> FitView:
    """The view of a stored fit, with its overlay figure over the trials it pooled."""
    from station.analysis.fit_figure import fit_overlay_image, rmse_guide  # loads matplotlib
    from station.model.oa import OAParams

    trials = [t for b in engine.fit_source_blocks() for t in observed_trials(store, b.id)]
    params = OAParams.from_dict(row.params)
    accepted = row.accepted
    assert row.rmse_m is not None, "a stored fit has its RMSE"
    return FitView(fit_id=row.id, rmse_m=float(row.rmse_m),
                   n_trials=row.n_trials, params=params.to_dict(),
                   fit_seconds=float(row.fit_seconds or 0.0),
                   image=fit_overlay_image(trials, params),
                   rmse_guide=rmse_guide(float(row.rmse_m),
                                         {t.geom.target_width_m for t in trials}),
                   estimates=tuple(
                       (name, float(e["value"]), float(e["se"]), bool(e["pinned_down"]))
                       for name, e in (row.detail or {}).get("estimates", {}).items()),
                   accepted=None if accepted is None else bool(accepted))


def stored_fit_view(store: Store, engine: SessionEngine) -> FitView | None:
    """The session's accepted fit, else its undecided one (after resume), else None."""
    row = store.latest_fit(engine.session_id, accepted_only=True) or \
        store.latest_fit(engine.session_id)
    if row is None or (row.accepted is not None and not row.accepted):
        return None  # only a rejected fit: a new one follows
    return fit_view_of(store, engine, row)
