"""A configuration problem: which file, which key, what is wrong.

Every way a configuration can be wrong ends up as one of these, printed as
one line `FILE: KEY: MESSAGE` (the format editors and CI logs understand),
so a user's mistake is never a traceback.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

Severity = Literal["error", "warning"]


@dataclass(frozen=True, slots=True)
class Problem:
    key: str  # dotted key with list indices: object[0].magnetic.addresses
    message: str
    severity: Severity = "error"

    def line(self, file: str) -> str:
        prefix = "" if self.severity == "error" else "warning: "
        return f"{file}: {self.key or '(file)'}: {prefix}{self.message}"


class ConfigError(Exception):
    """The configuration cannot be used; `problems` says why, one per key."""

    def __init__(self, file: str, problems: Sequence[Problem]) -> None:
        self.file = file
        self.problems = list(problems)
        super().__init__("\n".join(p.line(file) for p in self.problems))


def dotted(loc: Sequence[str | int]) -> str:
    """('object', 0, 'magnetic', 'port') -> 'object[0].magnetic.port'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out
