"""TOML text for the files hybridd writes (calibration files, generated configurations).

Reading is the standard library's `tomllib` (`load_file` only turns its
failures into one error that names the file); writing would take `tomli_w`, a
dependency for one small job, so this writes the shapes those files have:
tables of strings, numbers, booleans and (nested) arrays, numpy included,
with 2-D arrays a row per line. Floats use `repr`, which reads back exactly.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np


def load_file(path: str | Path, what: str, error: type[Exception]) -> dict:
    """The parsed file; raises `error` naming it (as `what`): missing, unreadable, not TOML."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{what} {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read {what} {p}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {p} is not TOML: {exc}") from None


def value(v: object) -> str:
    """One TOML value."""
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def table(name: str, items: dict[str, object]) -> list[str]:
    """The lines of one `[name]` table (2-D arrays a row per line), then a blank line."""
    lines = [f"[{name}]"]
    for k, v in items.items():
        if isinstance(v, np.ndarray) and v.ndim == 2:
            rows = ",\n".join("    " + value(row) for row in v)
            lines.append(f"{k} = [\n{rows},\n]")
        else:
            lines.append(f"{k} = {value(v)}")
    return [*lines, ""]
