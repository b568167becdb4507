"""Output URLs: `SCHEME://HOST[:PORT][?OPTION=VALUE&...]`, parsed once and refused with one line.

The schemes, their default ports and their options are the registered protocols' (`_registry`). Options go
in the query string, per URL (`vrchat://127.0.0.1?knees=1`); the helpers below read their values.
"""

from __future__ import annotations

import ipaddress
import re
import urllib.parse
from typing import NamedTuple

from ._registry import lookup, protocols, url_forms

_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"^(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*\.?$")
"""A DNS host name (RFC 1123 labels)."""


class OutputUrl(NamedTuple):
    """One parsed output URL."""

    scheme: str
    """A registered protocol's scheme (`protocols()`), lower case."""
    host: str
    """A host name or an IP address (IPv6 without brackets)."""
    port: int
    """1-65535: the URL's, or the scheme's default."""
    options: dict[str, str]
    """Query options (names checked against the protocol's `options`, values checked by the output)."""
    text: str
    """The URL as given."""


def _valid_host(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return bool(_HOSTNAME.match(host))


def parse_output_url(url: str, argument: str = "--stream") -> OutputUrl:
    """Parse `url`; a one-line ValueError naming `argument` and the registered protocols' URL forms for
    anything else (and, for an unknown scheme, the registered schemes)."""
    expected = f"{argument}: expected {url_forms()}, got {url!r}"
    if not isinstance(url, str):
        raise ValueError(expected)
    parsed = urllib.parse.urlsplit(url)
    scheme = parsed.scheme.lower()
    protocol = lookup(scheme)
    if protocol is None:
        registered = ", ".join(p.scheme for p in protocols())
        what = f"unknown scheme {scheme!r}" if scheme else "no scheme"
        raise ValueError(f"{expected} ({what}; registered: {registered})")
    if "@" in parsed.netloc or parsed.fragment:
        raise ValueError(expected)
    if parsed.path not in ("", "/"):
        raise ValueError(f"{expected} (a URL here has no path)")
    try:
        port = parsed.port  # urllib raises for a port that is no number or out of 0-65535
    except ValueError:
        raise ValueError(expected) from None
    host = parsed.hostname or ""
    if not host or not _valid_host(host) or port == 0:
        raise ValueError(expected)
    if port is None:
        port = protocol.default_port
        if port is None:
            raise ValueError(f"{expected} ({scheme}:// needs a port)")
    try:
        pairs = urllib.parse.parse_qsl(
            parsed.query, keep_blank_values=True, strict_parsing=bool(parsed.query)
        )
    except ValueError:
        raise ValueError(
            f"{argument} {url!r}: cannot read the options {parsed.query!r} (use NAME=VALUE&...)"
        ) from None
    options: dict[str, str] = {}
    allowed = protocol.options
    for key, value in pairs:
        if key not in allowed:
            takes = ", ".join(sorted(allowed)) if allowed else "no options"
            raise ValueError(f"{argument} {url!r}: unknown option {key!r}; {scheme}:// takes {takes}")
        if key in options:
            raise ValueError(f"{argument} {url!r}: option {key!r} given twice")
        options[key] = value
    return OutputUrl(scheme, host, int(port), options, url)


def flag_option(url: OutputUrl, name: str, default: bool, argument: str = "--stream") -> bool:
    """A 0/1 query option."""
    value = url.options.get(name)
    if value is None:
        return default
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{argument} {url.text!r}: option {name} must be 0 or 1, got {value!r}")


def int_option(
    url: OutputUrl, name: str, default: int, allowed: range | tuple[int, ...], argument: str = "--stream"
) -> int:
    """An integer query option, one of `allowed`."""
    value = url.options.get(name)
    if value is None:
        return default
    try:
        number = int(value)
    except ValueError:
        number = None
    if number is None or number not in allowed:
        choices = (
            f"{allowed.start} to {allowed.stop - 1}"
            if isinstance(allowed, range)
            else " or ".join(map(str, allowed))
        )
        raise ValueError(f"{argument} {url.text!r}: option {name} must be {choices}, got {value!r}")
    return number


def vector_option(
    url: OutputUrl, name: str, default: tuple[float, float, float], argument: str = "--stream"
) -> tuple[float, float, float]:
    """A query option of three finite numbers `X,Y,Z`."""
    value = url.options.get(name)
    if value is None:
        return default
    try:
        numbers = tuple(float(v) for v in value.split(","))
    except ValueError:
        numbers = ()
    if len(numbers) != 3 or not all(abs(v) < 10.0 for v in numbers):
        raise ValueError(
            f"{argument} {url.text!r}: option {name} must be X,Y,Z in metres (each under 10), got {value!r}"
        )
    return numbers  # type: ignore[return-value]
