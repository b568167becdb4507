"""The registry of output protocols: each protocol module declares itself here, at import.

A `Protocol` says everything the rest of the package needs of a URL scheme: its default port, the query
options it reads (with their help), one line of help, and how to open it. URL parsing (`_url`), the help of
`--stream` (`url_forms`, `stream_help`), opening and closing (`_outputs`) all read the registry, so a new
protocol is one module that calls `register` (docs/live.md, "Adding an output protocol").
"""

from __future__ import annotations

import re
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

from ._pose import DEFAULT_HEAD_OFFSET

if TYPE_CHECKING:
    from ._outputs import OutputFrame
    from ._url import OutputUrl

_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*$")
"""A URL scheme (RFC 3986), lower case: `urllib.parse` lowers the scheme of every URL it reads."""


class OutputSettings(NamedTuple):
    """The keyword defaults of `open_outputs`, handed to every protocol's `open`; a URL's own options
    override them. A protocol reads what it needs and ignores the rest."""

    argument: str = "--stream"
    """The command-line flag that errors name."""
    knees: bool = False
    """VRChat: also send the knees as trackers 4 and 5."""
    head: bool = True
    """VRChat: send the head (for VRChat to align its space with the tracker's)."""
    head_offset: tuple[float, float, float] = DEFAULT_HEAD_OFFSET
    """Metres from the waist to the head in the waist's heading frame (x forward, y left, z up)."""
    vmt_index: int = 0
    """VMT: the hip's tracker index (the feet take the next two)."""
    vmt_mode: int = 1
    """VMT: 1 = tracker, 7 = tracker in VIVE Tracker compatible mode."""


class Output(typing.Protocol):
    """What a protocol's `open` returns: one open output, fed one `OutputFrame` per tracker frame."""

    url: str
    """The URL as given (for `Outputs.counts` and the summary)."""
    sent: int
    """Frames that went out."""
    refused: int
    """Frames the network (or a slow client) refused; sending never raises for a missing receiver."""
    needs_pose: bool
    """Whether `send` reads `frame.pose` (then `open_outputs` builds the skeleton's `LegChain`)."""

    def send(self, frame: OutputFrame) -> None: ...

    def describe(self) -> str:
        """One line for the commands to print, e.g. `sent 270 frames to vmc://127.0.0.1:39539`."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Protocol:
    """One output protocol, as its module declares it (`register(Protocol(...))`)."""

    scheme: str
    """The URL scheme, lower case: `vmc` for `vmc://HOST[:PORT]`."""
    default_port: int | None
    """The port used where the URL gives none (the receiving program's); None: the URL must give one."""
    help: str
    """One line for the help of `--stream`: what goes out, to what (no full stop: `stream_help` adds the
    options after it)."""
    open: Callable[[OutputUrl, OutputSettings], Output]
    """Opens one output for a parsed URL (its options already checked against `options`); raises a
    one-line ValueError naming `settings.argument` and the URL for a bad option value or an unusable
    host or port."""
    options: Mapping[str, str] = field(default_factory=dict)
    """The query options (`?knees=1`) the output reads, each with its help, which starts with the value's
    form: `{"knees": "0|1: also send the knees (default 0)"}` (shown as `?knees=0|1: ...`). Any other
    option is refused."""

    def __post_init__(self):
        if not isinstance(self.scheme, str) or not _SCHEME.match(self.scheme):
            raise ValueError(f"Protocol.scheme must be a lower-case URL scheme, got {self.scheme!r}")
        port = self.default_port
        if port is not None and (isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536):
            raise ValueError(f"Protocol {self.scheme}: default_port must be 1-65535 or None, got {port!r}")
        if not isinstance(self.help, str) or not self.help.strip() or "\n" in self.help:
            raise ValueError(f"Protocol {self.scheme}: help must be one line of text, got {self.help!r}")
        if not callable(self.open):
            raise ValueError(f"Protocol {self.scheme}: open must be callable, got {self.open!r}")
        bad = [name for name, text in dict(self.options).items() if not name or not isinstance(text, str)]
        if bad:
            raise ValueError(f"Protocol {self.scheme}: options must map names to help text, got {bad}")
        object.__setattr__(self, "options", types.MappingProxyType(dict(self.options)))

    @property
    def form(self) -> str:
        """The URL's form: `vmc://HOST[:PORT]`, or `udp://HOST:PORT` where a port is required."""
        return f"{self.scheme}://HOST{'[:PORT]' if self.default_port is not None else ':PORT'}"


_PROTOCOLS: dict[str, Protocol] = {}
"""The registered protocols by scheme, in the order they were registered."""


def register(protocol: Protocol) -> Protocol:
    """Add `protocol` to the registry (a protocol module calls this at import); returns it.
    A scheme is registered once: `unregister` it first to replace it."""
    if not isinstance(protocol, Protocol):
        raise ValueError(f"register: expected a Protocol, got {protocol!r}")
    if protocol.scheme in _PROTOCOLS:
        raise ValueError(f"register: {protocol.scheme}:// is already registered")
    _PROTOCOLS[protocol.scheme] = protocol
    return protocol


def unregister(scheme: str) -> Protocol:
    """Remove the protocol of `scheme` from the registry; returns it."""
    if scheme not in _PROTOCOLS:
        raise ValueError(f"unregister: {scheme!r} is not registered; registered: {', '.join(_PROTOCOLS)}")
    return _PROTOCOLS.pop(scheme)


def protocols() -> tuple[Protocol, ...]:
    """The registered protocols, in the order they were registered (the built-in ones first)."""
    return tuple(_PROTOCOLS.values())


def lookup(scheme: str) -> Protocol | None:
    """The protocol registered for `scheme` (lower case), or None."""
    return _PROTOCOLS.get(scheme)


def url_forms() -> str:
    """The URL forms of every registered protocol, for errors: `vmc://HOST[:PORT] (default port 39539),
    vrchat://HOST[:PORT] (default 9000), ..., udp://HOST:PORT or ws://HOST:PORT, PORT in 1-65535`."""
    if not _PROTOCOLS:
        return "a registered output protocol's URL (none is registered)"
    forms = []
    for protocol in _PROTOCOLS.values():
        if protocol.default_port is None:
            forms.append(protocol.form)
        else:
            default = "default port" if not forms else "default"
            forms.append(f"{protocol.form} ({default} {protocol.default_port})")
    listed = forms[0] if len(forms) == 1 else f"{', '.join(forms[:-1])} or {forms[-1]}"
    return f"{listed}, PORT in 1-65535"


def stream_help() -> str:
    """What `--stream URL` takes (`llt track --help`, `llt live --help`): per registered protocol one
    sentence, its URL form, default port, help and options, e.g. `vrchat://HOST[:PORT] (default port
    9000): VRChat's OSC trackers ...; ?knees=0|1: also send the knees ... (default 0); ...`."""
    sentences = []
    for protocol in _PROTOCOLS.values():
        port = f" (default port {protocol.default_port})" if protocol.default_port is not None else ""
        options = "".join(f"; ?{name}={text}" for name, text in protocol.options.items())
        sentences.append(f"{protocol.form}{port}: {protocol.help}{options}.")
    return " ".join(sentences)
