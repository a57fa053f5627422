"""A capture a command cannot read: what is wrong with it, said the one way every command
says it."""

from __future__ import annotations

import sys

from hybridd.recording.capture import CaptureConfigError


def refused(prog: str, exc: Exception) -> int:
    """Say why a capture cannot be read (its configuration's problems one a line, else
    `prog: reason`) and give the exit status, 2."""
    if isinstance(exc, CaptureConfigError):
        print("\n".join(exc.lines), file=sys.stderr)
    else:
        print(f"{prog}: {exc}", file=sys.stderr)
    return 2
