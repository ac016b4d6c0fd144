"""What a reader returns: the raw per-vehicle streams of one log file and what it used."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ndp_cli.logs.streams import VehicleStreams


@dataclasses.dataclass(frozen=True)
class TopicUse:
    topic: str  # topic / ULog message / CSV column group
    msgtype: str
    vehicle: str
    stream: str  # odometry, esc, imu, setpoint, battery
    messages: int


@dataclasses.dataclass(frozen=True)
class LogSource:
    path: Path
    format: str
    streams: tuple[VehicleStreams, ...]
    topics_used: tuple[TopicUse, ...]
    topics_present: tuple[str, ...]
    notes: tuple[str, ...] = ()
