"""Log format from content (magic bytes, CSV header), not from the file name."""

from __future__ import annotations

from pathlib import Path

from ..errors import DataError

FORMATS = ("ulog", "tlog", "dataflash", "mcap", "ulog-csv", "csv", "thesis-csv")

ULOG_MAGIC = b"ULog\x01\x12\x35"
MCAP_MAGIC = b"\x89MCAP0\r\n"
DATAFLASH_MAGIC = b"\xa3\x95\x80"  # HEAD1 HEAD2 and the first FMT message's id
THESIS_HEADER = ("time", "angle.x", "angle.y")


def detect_format(path: Path) -> str:
    """One of FORMATS; DataError for an empty file or unrecognised content."""
    path = Path(path)
    if path.is_dir():
        if any(path.glob("*.csv")):
            return "ulog-csv"
        raise DataError("folder holds no CSV files (expected pyulog ulog2csv output)", str(path))
    if not path.exists():
        raise DataError("file not found", str(path))
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head:
        raise DataError("file is empty", str(path))
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if len(head) > 9 and head[8] in (0xFE, 0xFD):  # 8-byte big-endian timestamp [us], then MAVLink v1/v2 magic
        stamp = int.from_bytes(head[:8], "big")
        if 0 < stamp < 2**62:
            return "tlog"
    try:
        first = head.decode("utf-8").splitlines()[0]
    except (UnicodeDecodeError, IndexError):
        first = ""
    names = [c.strip() for c in first.split(",")]
    if len(names) >= 2 and all(n and n.isprintable() for n in names):
        if tuple(names[:3]) == THESIS_HEADER:
            return "thesis-csv"
        if names[0] == "timestamp":
            return "ulog-csv"
        return "csv"
    raise DataError("not a flight log (no ULog, MAVLink tlog, DataFlash, MCAP or CSV content)", str(path))
