"""Writing a configuration back to TOML (generated configs for the demo, tests, benchmarks).

A small emitter for the shapes the configuration has (tables, arrays of
tables, strings, numbers, booleans, arrays of those): reading is the
standard library's `tomllib`, and `tomli_w` would be a dependency for this
one job. Floats use `repr`, which reads back exactly. None means "leave the
key out" (the file's default).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping


def _scalar(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table(v: object) -> bool:
    return isinstance(v, Mapping)


def _is_table_array(v: object) -> bool:
    return isinstance(v, list | tuple) and bool(v) and all(_is_table(x) for x in v)


def _emit(path: str, table: Mapping[str, object], out: list[str], header: str | None) -> None:
    if header is not None:
        out.append(header)
    for k, v in table.items():
        if v is None or _is_table(v) or _is_table_array(v):
            continue
        out.append(f"{k} = {_scalar(v)}")
    out.append("")
    for k, v in table.items():
        sub = f"{path}.{k}" if path else k
        if _is_table(v):
            _emit(sub, v, out, f"[{sub}]")  # type: ignore[arg-type]
        elif _is_table_array(v):
            for item in v:  # type: ignore[union-attr]
                _emit(sub, item, out, f"[[{sub}]]")


def dumps(doc: Mapping[str, object]) -> str:
    out: list[str] = []
    _emit("", doc, out, None)
    return "\n".join(out).lstrip("\n")
