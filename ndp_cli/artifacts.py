"""Atomic writes, content hashes and manifests shared by every stage.

A stage writes beside its target and renames into place, so an interrupted
stage leaves the old artifact or none, never a torn one.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ndp_cli import __version__
from ndp_cli.errors import ArtifactError

MANIFEST_NAME = "manifest.json"


def sha256_file(path: str | Path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes (a folder: of its files' names and bytes, sorted)."""
    path = Path(path)
    digest = hashlib.sha256()
    if path.is_dir():
        for sub in sorted(p for p in path.rglob("*") if p.is_file()):
            digest.update(str(sub.relative_to(path)).encode())
            digest.update(sha256_file(sub).encode())
        return digest.hexdigest()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` on success.

    Works for files and folders: whatever the caller creates at the yielded
    path replaces ``target`` only when the block exits without an exception.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    staged = tmp / target.name
    try:
        yield staged
        if not staged.exists():
            raise ArtifactError("stage produced nothing", path=target)
        if target.is_dir() and not target.is_symlink():
            old = tmp / (target.name + ".old")
            os.replace(target, old)
            os.replace(staged, target)
        else:
            os.replace(staged, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_text_atomic(target: str | Path, text: str) -> Path:
    """Write ``text`` to ``target`` atomically and return the path."""
    with atomic_path(target) as tmp:
        tmp.write_text(text)
    return Path(target)


def json_text(obj: Any) -> str:
    """The JSON text every artifact uses: indented, sorted keys, numpy-aware, ending in a newline."""
    return json.dumps(obj, indent=2, sort_keys=True, default=json_default) + "\n"


def write_json_atomic(target: str | Path, obj: Any) -> Path:
    return write_text_atomic(target, json_text(obj))


def json_default(obj: Any) -> Any:
    """``json.dumps`` fallback for numpy scalars and arrays and paths."""
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def make_manifest(
    stage: str,
    schema_version: int,
    inputs: list[str | Path] | None = None,
    parameters: dict[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """A manifest dict: schema version, inputs with content hashes, parameters, tool version, time."""
    return {
        "stage": stage,
        "schema_version": schema_version,
        "tool": "ndp",
        "tool_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "inputs": [{"path": str(p), "sha256": sha256_file(p)} for p in (inputs or [])],
        "parameters": parameters or {},
        **extra,
    }


def read_manifest(folder: str | Path, stage: str, supported_versions: tuple[int, ...]) -> dict[str, Any]:
    """Read ``folder/manifest.json`` and refuse a wrong stage or an unknown schema version."""
    path = Path(folder) / MANIFEST_NAME
    if not path.is_file():
        raise ArtifactError(f"no {MANIFEST_NAME}; expected the output folder of 'ndp {stage}'", path=folder)
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"unreadable JSON ({exc.msg} at line {exc.lineno})", path=path) from exc
    if manifest.get("stage") != stage:
        raise ArtifactError(
            f"written by stage '{manifest.get('stage')}', expected '{stage}'", path=path, field="stage"
        )
    version = manifest.get("schema_version")
    if version not in supported_versions:
        raise ArtifactError(
            f"schema version {version} is not supported (this ndp reads {list(supported_versions)}); "
            "re-run the stage with this version of ndp",
            path=path,
            field="schema_version",
        )
    return manifest
