"""The `llt` command line: a thin caller over the library.

Each subcommand lives in its own module under `training/app/commands/` and exposes
`register(subparsers) -> argparse.ArgumentParser` (which sets `func` on the parser with
`set_defaults(func=...)`). Modules are discovered here, so adding a command touches no shared file.
Commands import their heavy dependencies (JAX, OpenCV) inside `func`, so `llt --help` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from importlib import metadata

from training.app import commands as _commands


def _version() -> str:
    try:
        return metadata.version("llt-jax")
    except metadata.PackageNotFoundError:  # running from a source tree that was not installed
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="llt",
        description=(
            "llt-jax: lower-limb motion embodiment in VR from a single waist-worn depth camera. "
            "Markers on the shoes -> foot poses -> Lower Limb Transformer -> trunk velocity and turn "
            "-> walking path -> leg inverse kinematics."
        ),
        epilog="Run `llt COMMAND --help` for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"llt-jax {_version()}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 0
    from llt_jax import enable_compilation_cache

    enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, OSError) as err:
        # Library errors name the file, key or argument; show them without a traceback.
        print(f"llt: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
