"""One exception class per kind of failure; the CLI turns them into one-line messages."""


class StationError(Exception):
    """Base class: a failure the user can act on. ``str(err)`` is the whole message."""


class ProtocolError(StationError):
    """A protocol file is missing, unreadable or breaks a rule (the message names the key)."""


class StoreError(StationError):
    """The database cannot be opened or written (not SQLite, newer schema, read-only, full)."""


class SessionError(StationError):
    """An operation does not fit the session's current state."""


class FitError(StationError):
    """The OA parameters cannot be identified from the given trials."""
