"""`udp://HOST:PORT` (port required): the JSON line (`_json_line`), one datagram per frame, fire and forget.

A line over `MAX_DATAGRAM` bytes is not sent (counted as refused); a receiver that is not there is counted,
never raised (`UdpSender`).
"""

from __future__ import annotations

from ._registry import OutputSettings, Protocol, register
from ._udp_socket import UdpSender
from ._url import OutputUrl

MAX_DATAGRAM = 65000
"""Bytes: the largest JSON line sent as one UDP datagram (IPv4's limit is 65507)."""


class UdpJsonOutput:
    """`udp://HOST:PORT`: one JSON line per frame, one datagram each (fire and forget)."""

    needs_pose = False

    def __init__(self, url: OutputUrl, argument: str = "--stream"):
        self.url = url.text
        self.sender = UdpSender(url, argument)
        self.sent = 0
        self.refused = 0

    def send(self, frame) -> None:
        data = frame.json_line
        if len(data) <= MAX_DATAGRAM and self.sender.send(data):  # a message over one datagram: refused
            self.sent += 1
        else:
            self.refused += 1

    def describe(self) -> str:
        refused = f" ({self.refused} refused by the network)" if self.refused else ""
        return f"sent {self.sent} frames to {self.url}{refused}"

    def close(self) -> None:
        self.sender.close()


def _open(url: OutputUrl, settings: OutputSettings) -> UdpJsonOutput:
    return UdpJsonOutput(url, settings.argument)


PROTOCOL = register(
    Protocol(scheme="udp", default_port=None, help="the JSON line, one datagram per frame", open=_open)
)
