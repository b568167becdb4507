"""Test helpers for what goes over loopback (imported by the tests, not collected: no test_ prefix)."""

from __future__ import annotations

import socket
import threading
import time

from pythonosc import osc_server
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.parsing import osc_types


class UdpReceiver:
    """A plain UDP socket on loopback collecting datagrams in a thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.data: list[bytes] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                self.data.append(self.sock.recv(65536))
            except TimeoutError:
                continue

    def wait(self, count: int, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.data) < count and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self):
        self.stop.set()
        self.thread.join()
        self.sock.close()


class OscReceiver:
    """A python-osc server on loopback that records every datagram: whether it is a bundle, and each
    message's address, OSC type tags and arguments. A blocking server in a thread, so that datagrams are
    handled one at a time in arrival order (the threading server's handler threads may reorder them)."""

    def __init__(self):
        self.datagrams: list[tuple[bool, list[tuple[str, str, list]]]] = []
        self.calls: list[tuple[str, tuple]] = []
        receiver = self

        class Recording(Dispatcher):
            def call_handlers_for_packet(self, data, client_address):
                receiver.record(data)
                return super().call_handlers_for_packet(data, client_address)

        dispatcher = Recording()
        dispatcher.set_default_handler(lambda address, *args: self.calls.append((address, args)))
        self.server = osc_server.BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.02,), daemon=True)
        self.thread.start()

    def record(self, data: bytes) -> None:
        bundle = OscBundle.dgram_is_bundle(data)
        contents = list(OscBundle(data)) if bundle else [OscMessage(data)]
        messages = []
        for m in contents:
            assert isinstance(m, OscMessage), "no nested bundles"
            _, index = osc_types.get_string(m.dgram, 0)
            tags, _ = osc_types.get_string(m.dgram, index)
            messages.append((m.address, tags.lstrip(","), m.params))
        self.datagrams.append((bundle, messages))

    def wait(self, count: int, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.datagrams) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)  # and nothing more than expected after that

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
