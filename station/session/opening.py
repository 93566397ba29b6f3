"""How a session's engine is opened on the live station: Create, Resume, and the sessions
a previous run left unfinished (found at start-up).

The station (:class:`station.session.controller.StationController`) gives the engine to a
new :class:`~station.session.live.LiveSession`; here are the checks of the operator's
input (each refusal a :class:`~station.errors.StationError` naming what is wrong).
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping

from station.errors import StationError
from station.protocol.load import LoadedProtocol
from station.session.commands import Create, Resume
from station.session.engine import SessionEngine
from station.session.live_link import log_event
from station.store.db import Store
from station.vocabulary import (
    INPUT_SOURCES, SESSION_PURPOSES, InputSource, SessionPurpose, SessionStatus)

_PSEUDONYM_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"


def new_pseudonym() -> str:
    """A random participant code like ``P-7KQ2M`` (no names, nothing identifying)."""
    return "P-" + "".join(secrets.choice(_PSEUDONYM_ALPHABET) for _ in range(5))


def input_source_of(value: str) -> InputSource:
    """``value`` as an InputSource; StationError (a message for the operator) otherwise."""
    if value not in INPUT_SOURCES:
        raise StationError(f"unknown input source {value!r}; valid: {', '.join(INPUT_SOURCES)}")
    return InputSource(value)


def purpose_of(value: str) -> SessionPurpose:
    """``value`` as a SessionPurpose; StationError (a message for the operator) otherwise."""
    if value not in SESSION_PURPOSES:
        raise StationError(f"unknown session purpose {value!r}; valid: "
                           f"{', '.join(SESSION_PURPOSES)}")
    return SessionPurpose(value)


def create_engine(store: Store, protocols: Mapping[str, LoadedProtocol],
                  default_protocol: LoadedProtocol,
                  command: Create) -> tuple[SessionEngine, tuple[InputSource, ...]]:
    """A new session's engine and its participants' inputs (Create)."""
    source = input_source_of(command.input_source)
    code = (command.code or "").strip() or new_pseudonym()
    loaded = protocols.get(command.protocol or default_protocol.name)
    if loaded is None:
        raise StationError(f"unknown protocol {command.protocol!r}; valid: "
                           f"{', '.join(protocols)}")
    seed = secrets.randbits(31) if command.seed is None else command.seed
    purpose = purpose_of(command.purpose)
    if loaded.protocol.participants_per_session != 2:
        engine = SessionEngine.create(store, loaded, code, seed, input_source=source,
                                      synthetic=source == InputSource.SIMULATED,
                                      purpose=purpose)
        return engine, (source,)
    sources = (source, input_source_of(command.second_input_source or source))
    second = (command.second_code or "").strip() or new_pseudonym()
    if second == code:
        raise StationError(f"the two participants need different codes (both {code!r})")
    engine = SessionEngine.create(
        store, loaded, code, seed, input_source=source,
        synthetic=all(x == InputSource.SIMULATED for x in sources),
        second_participant_code=second, purpose=purpose)
    log_event(store, engine.session_id, "slot_inputs", {"inputs": [str(x) for x in sources]})
    return engine, sources


def resume_engine(store: Store,
                  command: Resume) -> tuple[SessionEngine, tuple[InputSource, ...]]:
    """An interrupted session's engine, resumed, and its participants' inputs (Resume)."""
    engine = SessionEngine.load(store, int(command.session_id))
    engine.resume()  # it logs the finished trials per block (session_resumed)
    row = store.get_session(engine.session_id)
    first = input_source_of(command.input_source or row.input_source)
    if engine.second_participant_id is None:
        return engine, (first,)
    stored = [ev.detail["inputs"] for ev in store.events_of(engine.session_id)
              if ev.kind == "slot_inputs"]
    return engine, (first, input_source_of(stored[-1][1]) if stored else first)


def interrupt_found(store: Store, session_id: int, when: str) -> None:
    """Mark a session a previous run left open interrupted (``when``: what it was). One
    whose stored protocol text no longer parses is marked without its engine (it cannot
    be resumed; the audit trail says why)."""
    try:
        engine = SessionEngine.load(store, session_id)
    except (StationError, ValueError) as err:  # e.g. tomllib's error on a damaged text
        if store.get_session(session_id).status != SessionStatus.INTERRUPTED:
            with store.atomic():
                store.set_session_status(session_id, SessionStatus.INTERRUPTED)
                store.log_event(session_id, "session_interrupted",
                                {"reason": "found unfinished at start-up; its stored "
                                 f"protocol cannot be read: {err}"})
        return
    if engine.status != SessionStatus.INTERRUPTED:
        engine.mark_interrupted(
            "station stopped before consent (found at start-up)" if when == "before consent"
            else f"station stopped while the session was {engine.status} (found at start-up)")
