"""The live loop's exceptions: a refused move, an arm still busy, a session that cannot
be resumed."""

from __future__ import annotations

from squeeze_jax.core.schema import SchemaError

__all__ = ["ArmBusy", "MoveRefused", "SessionError"]


class MoveRefused(RuntimeError):
    """``move_to`` refuses a pose (unreachable, unsafe): the arm did not move."""


class ArmBusy(RuntimeError):
    """A ``move_to`` that timed out is still running when the next move must be sent: the
    session stops (the arm's pose is unknown, and a robot must not get a second motion
    while one runs). What was recorded stays; ``deploy`` resumes it."""


class SessionError(SchemaError):
    """A session folder that cannot be resumed with these arguments, or whose files are
    not this session's (a ``ValueError``; the message starts with the file)."""
