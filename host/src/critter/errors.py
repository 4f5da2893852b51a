"""The host tool's one error type: a message that says what to do, shown as one line."""

from __future__ import annotations


class CritterError(Exception):
    """A failure the user can fix; the CLI prints `error: <message>` and exits 2."""
