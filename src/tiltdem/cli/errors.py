"""The one way every command reports a problem: a line on stderr, and the exit status."""

from __future__ import annotations

import sys


def fail(message: str, status: int = 2) -> int:
    """``tiltdem: error: <message>`` on stderr; returns the exit status (2: bad input)."""
    print(f"tiltdem: error: {message}", file=sys.stderr)
    return status


def warn(message: str) -> None:
    """``tiltdem: warning: <message>`` on stderr."""
    print(f"tiltdem: warning: {message}", file=sys.stderr)
