"""A small TOML writer for ndp's own files (vehicle and model files).

Reading uses :mod:`tomllib`; writing covers what those files hold: strings,
numbers, booleans, lists of scalars, nested tables and arrays of tables.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ndp_cli.errors import NdpError


def read_toml(path: str | Path, error: type[NdpError] = NdpError) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise error("no such file", path=path)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"not valid TOML ({exc})", path=path) from exc
    except UnicodeDecodeError as exc:
        raise error("not a text file", path=path) from exc


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    if hasattr(value, "item"):  # numpy scalar
        return _scalar(value.item())
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _scalar(key)


def dumps_toml(data: Mapping[str, Any], header_comment: str | None = None) -> str:
    lines: list[str] = []
    if header_comment:
        lines += [f"# {line}" if line else "#" for line in header_comment.splitlines()]

    def is_table_array(v: Any) -> bool:
        return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)

    def emit(table: Mapping[str, Any], prefix: str, array: bool = False) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping) and not is_table_array(v)}
        tables = {k: v for k, v in table.items() if isinstance(v, Mapping) or is_table_array(v)}
        if prefix and (scalars or not tables or array):
            if lines:
                lines.append("")
            lines.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{_key(k)} = {_scalar(v)}")
        for k, v in tables.items():
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, Mapping):
                emit(v, name)
            else:
                for item in v:
                    emit(item, name, array=True)

    emit(data, "")
    return "\n".join(lines) + "\n"
