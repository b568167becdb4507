"""`ws://HOST:PORT` (port required): the JSON line (`_json_line`) to every client of a WebSocket server
the tracker hosts.

The server (the `websockets` library) runs in a background thread with its own asyncio event loop. The
tracker's thread only hands each frame's line to that loop (`call_soon_threadsafe`: it never waits), and
the loop writes it, as one text message, to every open connection whose unsent data is under
`max_buffer` bytes; a slower client misses that frame (counted in `refused`) instead of stalling the
tracker or growing its buffer without bound. Clients connect at `ws://HOST:PORT/` (any path) and need
send nothing; what they send is ignored. HOST is the interface to listen on (0.0.0.0: all).
"""

from __future__ import annotations

import asyncio
import threading

from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.exceptions import ConnectionClosed

from ._registry import OutputSettings, Protocol, register
from ._url import OutputUrl

MAX_BUFFER = 1 << 18
"""Bytes of unsent data above which a client misses frames (about a hundred JSON lines)."""


class WebSocketOutput:
    """The JSON line over WebSocket (module docstring). `sent`: frames delivered, summed over clients;
    `refused`: frames a slow client missed; `clients`: the connections open now."""

    needs_pose = False

    def __init__(self, url: OutputUrl, argument: str = "--stream", *, max_buffer: int = MAX_BUFFER):
        self.url = url.text
        self.max_buffer = int(max_buffer)
        self.sent = 0
        self.refused = 0
        self._clients = 0
        self.loop = asyncio.new_event_loop()
        self._server = None
        self._stop: asyncio.Event | None = None
        started = threading.Event()
        failure: list[BaseException] = []

        async def handler(connection: ServerConnection) -> None:
            self._clients += 1
            try:
                async for _ in connection:  # read and drop whatever the client sends, until it closes
                    pass
            except ConnectionClosed:  # e.g. reset by the client: it is gone either way
                pass
            finally:
                self._clients -= 1

        async def main() -> None:
            self._stop = asyncio.Event()
            try:
                self._server = await serve(handler, url.host, url.port, compression=None)
            except BaseException as err:  # noqa: BLE001 - handed to the opening thread, which raises it
                failure.append(err)
                return
            finally:
                started.set()
            await self._stop.wait()
            self._server.close()
            await self._server.wait_closed()

        def run() -> None:
            asyncio.set_event_loop(self.loop)
            try:
                self.loop.run_until_complete(main())
            finally:
                self.loop.close()

        self.thread = threading.Thread(target=run, name=f"llt ws {url.host}:{url.port}", daemon=True)
        self.thread.start()
        started.wait()
        if failure:
            self.thread.join()
            raise ValueError(
                f"{argument} {url.text!r}: cannot listen on {url.host}:{url.port} ({failure[0]})"
            )
        self.port = self._server.sockets[0].getsockname()[1]

    @property
    def clients(self) -> int:
        """The clients connected now (updated on the server's loop; read from any thread)."""
        return self._clients

    def _broadcast(self, data: bytes) -> None:  # on the server's loop
        for connection in self._server.connections:
            transport = connection.transport
            if transport is None or transport.get_write_buffer_size() > self.max_buffer:
                self.refused += 1
                continue
            broadcast([connection], data, text=True)
            self.sent += 1

    def send(self, frame) -> None:
        if not self.loop.is_closed():
            try:
                self.loop.call_soon_threadsafe(self._broadcast, frame.json_line)
            except RuntimeError:  # the loop closed in between
                pass

    def describe(self) -> str:
        refused = f" ({self.refused} missed by slow clients)" if self.refused else ""
        return f"sent {self.sent} frames to the clients of {self.url}{refused}"

    def close(self) -> None:
        if self.thread.is_alive() and self._stop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)
            self.thread.join(timeout=15)


def _open(url: OutputUrl, settings: OutputSettings) -> WebSocketOutput:
    return WebSocketOutput(url, settings.argument)


PROTOCOL = register(
    Protocol(
        scheme="ws",
        default_port=None,
        help="the JSON line to every client of a WebSocket server the tracker hosts on HOST:PORT",
        open=_open,
    )
)
