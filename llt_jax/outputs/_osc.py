"""OSC messages and bundles from python-osc's own encoding (no OSC encoding of our own).

The outputs send the same few addresses every frame, so each address's start (the address, its type tag
string and any arguments that never change, e.g. a VMC bone name or a VMT tracker index) is encoded once,
by `pythonosc.parsing.osc_types`, into an `OscAddress`; a frame then appends its values, each encoded by
the same `osc_types.write_float` / `write_int` / `write_string` that `OscMessageBuilder.build` calls, in
the same order: the bytes are exactly those of python-osc's builders (tests/test_outputs_osc.py compares
them) without the builders' cost of parsing every datagram they build again. A bundle is python-osc's
bundle header (built once by `OscBundleBuilder`) followed by each message's size and bytes, as
`OscBundleBuilder.build` writes them.

`osc_message` and `osc_bundle` build through python-osc's builders: the reference the fast path is held to.
"""

from __future__ import annotations

from collections.abc import Sequence

from pythonosc import osc_bundle_builder, osc_message_builder
from pythonosc.osc_message import OscMessage
from pythonosc.parsing import osc_types

_WRITERS = {"s": osc_types.write_string, "i": osc_types.write_int, "f": osc_types.write_float}

BUNDLE_HEADER = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY).build().dgram
"""python-osc's empty bundle, time tag "immediately": `#bundle`, then the time tag."""


def osc_message(address: str, type_tags: str, values: Sequence) -> OscMessage:
    """One OSC message with explicit OSC type tags (one letter per value: `s` string, `i` int32, `f`
    float32), so that e.g. an integral float is still sent as `f`; built by python-osc's builder."""
    if len(type_tags) != len(values):
        raise ValueError(f"{address}: {len(values)} values for type tags {type_tags!r}")
    builder = osc_message_builder.OscMessageBuilder(address)
    for tag, value in zip(type_tags, values, strict=True):
        builder.add_arg(value, tag)
    return builder.build()


def osc_bundle(messages: Sequence[OscMessage]) -> bytes:
    """The datagram of one OSC bundle of `messages`, time tag "immediately"; built by python-osc's builder."""
    builder = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    for message in messages:
        builder.add_content(message)
    return builder.build().dgram


class OscAddress:
    """One OSC address with its type tags and leading constant arguments, encoded once.

    `OscAddress("/VMC/Ext/Bone/Pos", "sfffffff", ["Hips"]).dgram(seven_floats)` is the datagram of
    `osc_message("/VMC/Ext/Bone/Pos", "sfffffff", ["Hips", *seven_floats]).dgram`, byte for byte."""

    def __init__(self, address: str, type_tags: str, leading: Sequence = ()):
        if len(leading) > len(type_tags) or any(t not in _WRITERS for t in type_tags):
            raise ValueError(
                f"{address}: type tags {type_tags!r} (s, i, f only) for {len(leading)} leading values"
            )
        self.address = address
        self.type_tags = type_tags
        self.prefix = osc_types.write_string(address) + osc_types.write_string("," + type_tags)
        self.prefix += b"".join(_WRITERS[t](v) for t, v in zip(type_tags, leading, strict=False))
        self.tail = type_tags[len(leading) :]
        self._writers = [_WRITERS[t] for t in self.tail]
        self._floats = set(self.tail) <= {"f"}

    def dgram(self, values: Sequence = ()) -> bytes:
        """The message's datagram with `values` after the leading arguments (one per remaining tag)."""
        if len(values) != len(self.tail):
            raise ValueError(f"{self.address}: {len(values)} values for type tags {self.tail!r}")
        if self._floats:
            return self.prefix + b"".join(map(osc_types.write_float, values))
        return self.prefix + b"".join([w(v) for w, v in zip(self._writers, values, strict=True)])


def bundle_dgram(messages: Sequence[bytes]) -> bytes:
    """One OSC bundle (time tag "immediately") of message datagrams, as `OscBundleBuilder.build` writes it:
    `BUNDLE_HEADER`, then per message its size (`osc_types.write_int`) and its bytes."""
    parts = [BUNDLE_HEADER]
    for message in messages:
        parts.append(osc_types.write_int(len(message)))
        parts.append(message)
    return b"".join(parts)


class OscSenderOutput:
    """Shared by the OSC outputs: a `UdpSender`, frame counts, the summary line."""

    def __init__(self, url_text: str, sender):
        self.url = url_text
        self.sender = sender
        self.sent = 0
        self.refused = 0

    def _send_all(self, datagrams: Sequence[bytes]) -> None:
        """Send one frame's datagrams: the frame counts as sent when all of them went out."""
        ok = True
        for data in datagrams:
            ok = self.sender.send(data) and ok
        if ok:
            self.sent += 1
        else:
            self.refused += 1

    def describe(self) -> str:
        refused = (
            f" ({self.refused} refused by the network: is the receiver running?)" if self.refused else ""
        )
        return f"sent {self.sent} frames to {self.url}{refused}"

    def close(self) -> None:
        self.sender.close()
