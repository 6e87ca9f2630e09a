"""The exceptions a user can cause. The CLI turns every `PfsmError` into one line and exit code 2."""

from __future__ import annotations


class PfsmError(Exception):
    """Base class of every error caused by user input (text, files, options)."""


class FSMError(PfsmError):
    """An FSM string that does not follow AutoMoDe's grammar or domains."""


class TraceError(PfsmError):
    """A trace file that is corrupt, truncated or does not match what was asked."""


class MissionError(PfsmError):
    """An unknown mission name or a bad mission option."""
