"""Reading the configuration file: TOML, then the models, then the cross-key checks.

`load_config` returns a configuration that can be used or raises
`ConfigError` holding every problem found (not just the first), each
naming its key, so one run of `hybridd check-config` shows them all.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from hybridd.config.checks import check
from hybridd.config.model import HybriddConfig
from hybridd.config.problems import ConfigError, Problem, dotted


@dataclass(frozen=True, slots=True)
class Loaded:
    config: HybriddConfig
    path: Path  # resolved: its folder is where relative paths in the file start
    warnings: list[Problem]
    given: Path | None = None  # as the caller named it (a symlink re-pointed is read anew)
    text: str = ""  # what was parsed

    @property
    def base_dir(self) -> Path:
        return self.path.parent


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "missing key"
    msg = str(err["msg"])
    value = err.get("input")
    if isinstance(value, str | int | float | bool) and not isinstance(value, dict):
        msg += f" (got {value!r})"
    return msg


def problems_of(exc: ValidationError) -> list[Problem]:
    """One Problem per pydantic error, with the dotted key."""
    return [Problem(dotted(e["loc"]), _message(e)) for e in exc.errors()]


def parse_config(text: str) -> tuple[HybriddConfig | None, list[Problem]]:
    """The models from TOML text (no file-system checks)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        return None, [Problem("", f"not valid TOML: {exc}")]
    try:
        return HybriddConfig.model_validate(doc), []
    except ValidationError as exc:
        return None, problems_of(exc)


def load_config(path: str | Path, *, ports_must_exist: bool = True) -> Loaded:
    """Read and check a configuration file; raises ConfigError listing every problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), [Problem("", "file does not exist")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), [Problem("", f"cannot read: {exc}")]) from None
    cfg, problems = parse_config(text)
    if cfg is not None:
        problems = check(cfg, p.resolve().parent, ports_must_exist=ports_must_exist)
    errors = [x for x in problems if x.severity == "error"]
    if errors or cfg is None:
        raise ConfigError(str(p), problems)
    return Loaded(cfg, p.resolve(), [x for x in problems if x.severity == "warning"], p, text)
