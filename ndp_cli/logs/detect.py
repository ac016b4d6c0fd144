"""Log format detection from content (magic bytes), not from the file name."""

from __future__ import annotations

from pathlib import Path

from ndp_cli.errors import InputDataError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
ULOG_MAGIC = b"ULog\x01\x12\x35"

ROS1, ROS2_FOLDER, DB3, MCAP, ULOG, CSV = "ros1-bag", "ros2-bag", "db3", "mcap", "ulog", "csv"


def _head(path: Path, n: int = 64) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def detect_format(path: str | Path) -> str:
    """One of ``ros1-bag``, ``ros2-bag`` (a folder), ``db3``, ``mcap``, ``ulog``, ``csv``."""
    path = Path(path)
    if not path.exists():
        raise InputDataError("no such file or folder", path=path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return ROS2_FOLDER
        raise InputDataError("folder has no metadata.yaml; expected a ROS2 bag folder", path=path)
    head = _head(path)
    if not head:
        raise InputDataError("empty file", path=path)
    if head.startswith(ROS1_MAGIC):
        return ROS1
    if head.startswith(MCAP_MAGIC):
        return MCAP
    if head.startswith(SQLITE_MAGIC):
        return DB3
    if head.startswith(ULOG_MAGIC):
        return ULOG
    if head.startswith(b"#ROSBAG"):
        first = head.split(b"\n")[0].decode(errors="replace")
        raise InputDataError(f"unsupported rosbag version '{first}'; expected '#ROSBAG V2.0'", path=path)
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = ""
    if text and "," in text.splitlines()[0]:
        return CSV
    raise InputDataError(
        "unrecognized log format; expected a ROS1 .bag, ROS2 bag folder, .db3, .mcap, PX4 .ulg or CSV", path=path
    )
