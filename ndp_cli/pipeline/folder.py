"""A chain's top folder (``ndp demo``, the swarm chain): a failed run never replaces a complete one.

A folder that holds a finished run (its record file, written last) waits beside it as
``OUT.previous`` while the new run writes in place. On success the previous run's stage
folders go; on any failure (Ctrl-C included) the new, partial folder goes to ``OUT.failed``
and the previous run comes back. Anything in the folder that a chain does not write stays.
A run killed mid-way is recovered by the next one.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from ndp_cli.artifacts import failed_beside
from ndp_cli.errors import InputDataError

STAGE_FOLDERS = ("campaign", "flight", "diagnose", "labels", "train", "report")  # and every fly_<controller>


def _written_by_chain(name: str, record: str) -> bool:
    return name in STAGE_FOLDERS or name == record or name.startswith("fly_")


def _drop_previous(out: Path, previous: Path, record: str) -> None:
    """After a finished run: the previous run's folders go; anything else in it comes back into ``out``."""
    for item in sorted(previous.iterdir()):
        if _written_by_chain(item.name, record) and item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        elif _written_by_chain(item.name, record):
            item.unlink()
        elif not os.path.lexists(out / item.name):
            os.replace(item, out / item.name)
    with contextlib.suppress(OSError):
        previous.rmdir()  # left in place when something could not go back


def _restore_previous(out: Path, previous: Path) -> None:
    """After a failed or killed run: its partial folder goes beside, the previous run comes back."""
    if os.path.lexists(out):
        os.replace(out, failed_beside(out))
    os.replace(previous, out)


@contextlib.contextmanager
def kept_until_done(out: Path, record: str) -> Iterator[None]:
    """Run the block (which writes ``out`` and, last, ``out / record``) with a finished run kept beside."""
    previous = out.with_name(f"{out.name}.previous")
    if previous.is_dir():  # a run killed before it finished or before it cleaned up
        if (out / record).is_file():
            _drop_previous(out, previous, record)
        else:
            _restore_previous(out, previous)
    if os.path.lexists(previous):
        raise InputDataError(f"{previous} holds files that could not go back into the folder; move them", path=out)
    kept = (out / record).is_file()
    if kept:
        os.replace(out, previous)
    try:
        yield
    except BaseException:
        if kept:
            _restore_previous(out, previous)
        raise
    if kept:
        _drop_previous(out, previous, record)
