"""The commands the station controller runs, one frozen dataclass each.

The UI (and tests, and the loop's finished-trial callback) build one of these and hand it to
:meth:`station.session.controller.StationController.post`; the controller's worker thread
runs it through one dispatch table (``StationController._handlers``), so ``grep StartBlock``
finds both who posts a command and what runs it. ``name`` is the command's name in the
audit trail (``operator_error`` / ``internal_error`` events).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, ClassVar

from station.vocabulary import InputSource, SessionPurpose


@dataclass(frozen=True)
class Create:
    """Register a new session (an empty ``code`` gets a random pseudonym, ``seed`` None a
    random seed) and start the loop for ``input_source``."""

    name: ClassVar[str] = "create"
    code: str = ""
    protocol: str | None = None
    input_source: str = InputSource.BROWSER
    seed: int | None = None
    purpose: str = SessionPurpose.STUDY
    #: a two-participant protocol: participant B's code (empty: a random pseudonym) and
    #: input (None: the same kind as A's)
    second_code: str = ""
    second_input_source: str | None = None


@dataclass(frozen=True)
class Resume:
    """Continue an interrupted session (with its stored input source unless given)."""

    name: ClassVar[str] = "resume"
    session_id: int
    input_source: str | None = None


@dataclass(frozen=True)
class Consent:
    """A participant's answer to the consent form (``slot`` 1: participant B of a dyad)."""

    name: ClassVar[str] = "consent"
    agreed: bool
    slot: int = 0
    client_id: int | None = None
    """The page that answered (None: not from a page); a one-participant session takes
    answers only from its participant's page."""


@dataclass(frozen=True)
class PaperConsent:
    """The operator records that participant ``slot`` (1: B of a dyad) consented on a
    signed paper form (``station ctl consent --on-paper``): stored as a paper consent with
    who confirmed it (``confirmed_by``), never as the participant's own answer on screen."""

    name: ClassVar[str] = "paper_consent"
    confirmed_by: str
    slot: int = 0


@dataclass(frozen=True)
class AssignPage:
    """Make the participant page ``client_id`` the screen of participant ``slot`` (0 = A,
    1 = B of a two-participant session; 0, the participant, of a one-participant session);
    ``client_id`` None takes the slot's screen away."""

    name: ClassVar[str] = "assign_page"
    slot: int
    client_id: int | None
    auto: bool = False
    """The station's own choice (a one-participant session's first page), not the
    operator's: it never replaces a page already assigned."""


@dataclass(frozen=True)
class StartBlock:
    name: ClassVar[str] = "start_block"


@dataclass(frozen=True)
class Pause:
    """Pause the block; the running trial ends aborted and is repeated later."""

    name: ClassVar[str] = "pause"


@dataclass(frozen=True)
class Unpause:
    """Continue a paused block (refused while finished trials are unsaved)."""

    name: ClassVar[str] = "unpause"


@dataclass(frozen=True)
class Abort:
    name: ClassVar[str] = "abort"
    reason: str = "operator"


@dataclass(frozen=True)
class ExtendBreak:
    name: ClassVar[str] = "extend_break"
    seconds: float = 60.0


@dataclass(frozen=True)
class SkipBreak:
    name: ClassVar[str] = "skip_break"


@dataclass(frozen=True)
class TlxRatings:
    """The six NASA-TLX ratings as the browser sent them (checked by the controller);
    ``slot``: whose (1: participant B of a dyad)."""

    name: ClassVar[str] = "tlx_ratings"
    ratings: Any
    slot: int = 0
    client_id: int | None = None  # the page that answered (as Consent)


@dataclass(frozen=True)
class TlxDraft:
    """One rating clicked on the NASA-TLX form, not submitted yet: the station keeps it for
    that participant and block, so a reloaded page shows it again (not a result)."""

    name: ClassVar[str] = "tlx_draft"
    scale: str
    value: Any
    slot: int = 0


@dataclass(frozen=True)
class TlxPairs:
    """The pairwise comparisons as (scale_a, scale_b, chosen) triples."""

    name: ClassVar[str] = "tlx_pairs"
    choices: Any
    slot: int = 0
    client_id: int | None = None  # the page that answered (as Consent)


@dataclass(frozen=True)
class AcceptFit:
    """Accept the fit (robot blocks may follow) or reject it (refit)."""

    name: ClassVar[str] = "accept_fit"
    accepted: bool = True


@dataclass(frozen=True)
class RepeatIndividualBlock:
    """Add a new individual block (new trials, the earlier block stays stored) when the
    fit lacks successful trials or was rejected; it runs next."""

    name: ClassVar[str] = "repeat_individual_block"


@dataclass(frozen=True)
class RetryStorage:
    """Try to store the trials kept in memory after a storage failure now."""

    name: ClassVar[str] = "retry_storage"


@dataclass(frozen=True)
class TrialDone:
    """A trial finished in the loop (posted by the loop's callback, never by the UI)."""

    name: ClassVar[str] = "trial_done"
    done: Any


@dataclass(frozen=True)
class TaskShown:
    """A participant page has drawn the task of a block's get-ready (``rendered``: the
    page answered a render request after the task; False: it was only sent)."""

    name: ClassVar[str] = "task_shown"
    client_id: int
    rendered: bool = True


@dataclass(frozen=True)
class ClientDisconnected:
    name: ClassVar[str] = "client_disconnected"
    client_id: int
    role: str


@dataclass(frozen=True)
class Log:
    """Write one event to the audit trail."""

    name: ClassVar[str] = "log"
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Mark:
    """Set ``event`` once every command posted before it has run (``wait_idle``)."""

    name: ClassVar[str] = "mark"
    event: threading.Event


@dataclass(frozen=True)
class Shutdown:
    """End the worker: store what can be stored, stop the loop, mark the session."""

    name: ClassVar[str] = "shutdown"


@dataclass(frozen=True)
class ExcludeSession:
    """Exclude a session from the study's results with a reason (an event; nothing is
    deleted), or with ``revoke`` take its exclusion back."""

    name: ClassVar[str] = "exclude_session"
    session_id: int
    reason: str
    revoke: bool = False


@dataclass(frozen=True)
class DeleteParticipant:
    """Delete every row and byte of a participant's data on their request (refused while
    their session runs in this station)."""

    name: ClassVar[str] = "delete_participant"
    code: str


Command = (Create | Resume | Consent | PaperConsent | AssignPage | StartBlock | Pause | Unpause | Abort | ExtendBreak
           | SkipBreak | TlxRatings | TlxPairs | AcceptFit | RepeatIndividualBlock
           | RetryStorage | TrialDone | TaskShown
           | ClientDisconnected | Log | Mark | Shutdown | ExcludeSession | DeleteParticipant)
"""Any command :meth:`~station.session.controller.StationController.post` accepts."""
