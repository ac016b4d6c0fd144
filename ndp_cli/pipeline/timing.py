"""The wall time of each stage of a pipeline, and its start and end told to a progress callback."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class StageTimer:
    """``timer(stage, fn)`` runs ``fn()``, tells ``say(stage, message)`` as it starts and ends, and keeps its
    wall time (s) in ``walls[stage]``; ``begin(stage)`` and ``end(stage)`` time a stage that runs beside others."""

    def __init__(self, say: Callable[[str, str], None] | None = None):
        self.say = say or (lambda stage, message: None)
        self.walls: dict[str, float] = {}
        self._begun: dict[str, float] = {}

    def __call__(self, stage: str, fn: Callable[[], Any]) -> Any:
        self.say(stage, "start")
        t0 = time.perf_counter()
        value = fn()
        self.walls[stage] = time.perf_counter() - t0
        self.say(stage, f"done in {self.walls[stage]:.1f} s")
        return value

    def begin(self, stage: str) -> None:
        """A stage that runs beside others starts now (:meth:`end` when it is done)."""
        self.say(stage, "start")
        self._begun[stage] = time.perf_counter()

    def end(self, stage: str, value: Any = None) -> Any:
        self.walls[stage] = time.perf_counter() - self._begun.pop(stage)
        self.say(stage, f"done in {self.walls[stage]:.1f} s")
        return value
