"""A UDP socket that never blocks the tracker and never raises for a missing receiver (the OSC outputs and
`udp://` send through it)."""

from __future__ import annotations

import socket

from ._url import OutputUrl


class UdpSender:
    """A non-blocking UDP socket connected to the URL's host and port (resolved once, at opening).

    Connected, so that a receiver that is not there shows up: after the host answers a datagram with ICMP
    "port unreachable", the next send fails with ConnectionRefusedError, which is counted (`refused`), as is
    a full socket buffer; nothing here raises while sending."""

    def __init__(self, url: OutputUrl, argument: str = "--stream"):
        try:
            info = socket.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)[0]
        except (socket.gaierror, UnicodeError) as err:
            raise ValueError(f"{argument} {url.text!r}: cannot resolve host {url.host!r} ({err})") from None
        self.sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.connect(info[4])
        except OSError as err:
            self.sock.close()
            raise ValueError(
                f"{argument} {url.text!r}: cannot send to {url.host}:{url.port} ({err})"
            ) from None

    def send(self, data: bytes) -> bool:
        """Send one datagram; False where the network refused it (nobody listening, buffer full)."""
        try:
            self.sock.send(data)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self.sock.close()
