"""Writing a configuration back to TOML (generated configs for the demo, tests, benchmarks).

Nested tables and arrays of tables on top of `hybridd.tomltext`'s values
(the configuration's shapes). None means "leave the key out" (the file's
default).
"""

from __future__ import annotations

from collections.abc import Mapping

from hybridd.tomltext import value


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
        out.append(f"{k} = {value(v)}")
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
