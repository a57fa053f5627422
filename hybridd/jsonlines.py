"""JSON-lines files read a line at a time, each bad line named by its number.

The files hybridd reads as JSON lines (ground truth, poses, a camera's
images and poses files) share the rules: blank lines (and, where a person
may annotate the file, lines starting with `#`) are skipped, a line that is
not JSON is an error naming the file and line, and a file that cannot be
opened an error naming the file; each reader raises its own error type.
Streamed, so an hour of truth at 100 Hz is never held as text.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path


def json_lines(
    path: str | Path, error: type[ValueError], *, comments: bool = False
) -> Iterator[tuple[int, object]]:
    """(line number from 1, document) of each line; `error(message)` for a line that is not
    JSON (or not UTF-8) and for a file that cannot be read."""
    try:
        fh = open(path, "rb")  # noqa: SIM115 (closed by the generator)
    except OSError as exc:
        raise error(f"{path}: cannot read it ({exc.strerror or exc})") from None
    with fh:
        for lineno, raw in enumerate(fh, 1):
            line = raw.strip()
            if not line or (comments and line.startswith(b"#")):
                continue
            try:
                yield lineno, json.loads(line)
            except (UnicodeDecodeError, json.JSONDecodeError):
                raise error(f"{path}:{lineno}: not a JSON line") from None
