"""MAVLink connection strings (the runner's and the simulated vehicle's link): the MAVSDK URL forms
and pymavlink's, parsed once into a `Link` (no import beyond the standard library).

Accepted (docs/formats.md, "MAVLink connection strings"):

- MAVSDK: `udp://[HOST]:PORT` and `udpin://HOST:PORT` listen (no host: every interface),
  `udpout://HOST:PORT` sends, `tcp://HOST:PORT` connects, `tcpin://HOST:PORT` listens,
  `serial://DEVICE[:BAUD]` (e.g. `serial:///dev/ttyUSB0:57600`);
- pymavlink: `udp:HOST:PORT` and `udpin:` listen, `udpout:`, `tcp:`, `tcpin:`, a device path
  `/dev/ttyACM0` with an optional `,BAUD` or `:BAUD`.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass

from ..errors import SettingError

#: link kinds: udpin/tcpin listen on HOST:PORT, udpout/tcp send to it, serial opens a device
KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
LISTENING = ("udpin", "tcpin")
DEFAULT_BAUD = 57600
#: URL scheme or pymavlink prefix -> link kind
_SCHEMES = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
_FORMS = ("udp://[HOST]:PORT, udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, serial:///dev/ttyUSB0[:BAUD], "
          "or pymavlink's udp:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0")
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,252})?$")


@dataclass(frozen=True)
class Link:
    """One MAVLink link: `kind` (KINDS), `host` and `port` for a network link, `device` and
    `baud` [bit/s] for a serial one."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def pymavlink(self) -> str:
        """The connection string pymavlink's `mavlink_connection` opens (a serial link's baud
        rate goes in its `baud` argument)."""
        return self.device if self.kind == "serial" else f"{self.kind}:{self.host}:{self.port}"


def _fail(text: str, problem: str):
    raise SettingError(f"{text!r}: {problem} (forms: {_FORMS})", setting="connect")


def _number(text: str, value: str, what: str, low: int, high: int) -> int:
    if not value.isdigit() or not low <= int(value) <= high:
        _fail(text, f"{what} {value!r} is not an integer in [{low}, {high}]")
    return int(value)


def _serial(text: str, spec: str) -> Link:
    device, baud = spec, str(DEFAULT_BAUD)
    for sep in (",", ":"):
        head, found, tail = spec.rpartition(sep)
        if found and tail.isdigit() and head:
            device, baud = head, tail
            break
    if not device.startswith("/") and not re.match(r"^COM\d+$", device) and not os.path.exists(device):
        _fail(text, f"serial device {device!r} is not a device path (/dev/...)")
    try:
        mode = os.stat(device).st_mode
    except OSError:
        mode = None  # a missing device is reported when it is opened
    if mode is not None and not stat.S_ISCHR(mode):
        _fail(text, f"{device} is not a serial device (a {'folder' if stat.S_ISDIR(mode) else 'file'})")
    return Link("serial", device=device, baud=_number(text, baud, "baud rate", 50, 20_000_000))


def parse_connection(text: str) -> Link:
    """The `Link` a connection string names; SettingError (setting "connect") naming the form
    expected for anything else: an unknown scheme, a port outside [0, 65535] (0 only where
    the link listens), a sending link without a host, a regular file as a serial device."""
    text = text.strip()
    if os.path.exists(text) and not text.startswith("/dev/"):
        return _serial(text, text)  # refused there: a file or folder is no serial device
    scheme, url, rest = text.partition("://")
    if not url:
        if text.startswith("/") or re.match(r"^COM\d+", text):
            return _serial(text, text)
        scheme, _, rest = text.partition(":")
    if scheme == "serial" and url:
        return _serial(text, rest)
    kind = _SCHEMES.get(scheme)
    if kind is None:
        _fail(text, "not a MAVLink connection string")
    host, colon, port = rest.rpartition(":")
    if not colon:
        _fail(text, "no PORT")
    port_number = _number(text, port, "port", 0, 65535)
    if not host:
        if kind not in LISTENING:
            _fail(text, f"a {scheme} link needs a HOST to send to")
        host = "0.0.0.0"
    if not _HOST.match(host):
        _fail(text, f"host {host!r} is not an address or host name")
    if port_number == 0 and kind not in LISTENING:
        _fail(text, "port 0 (a free port) only where the link listens (udp://, udpin://, tcpin://)")
    return Link(kind, host=host, port=port_number)
