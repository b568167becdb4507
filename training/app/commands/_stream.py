"""`--stream URL` of `llt track` and `llt live`: its help lists the registered output protocols.

The list is `llt_jax.outputs.stream_help()`, read from the protocols' registry. It is formatted only when a
help is printed, through argparse's `%(name)s` expansion of the action's attributes: importing
`llt_jax.outputs` loads JAX, and `llt --help` builds every command's parser (cli.py: it must stay fast).
"""

from __future__ import annotations

import argparse


class _RegisteredProtocols:
    """Formats as `llt_jax.outputs.stream_help()`, imported when first formatted."""

    def __str__(self) -> str:
        from llt_jax.outputs import stream_help

        return stream_help()


def add_stream_argument(parser: argparse.ArgumentParser, help: str) -> argparse.Action:
    """Add the repeatable `--stream URL` to `parser`; `help` says what it does and may place the
    protocols' list with `%(protocols)s` (else it follows `help`)."""
    if "%(protocols)s" not in help:
        help += ": %(protocols)s"
    action = parser.add_argument("--stream", action="append", default=None, metavar="URL", help=help)
    action.protocols = _RegisteredProtocols()
    return action
