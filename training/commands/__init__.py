"""Subcommands of `llt`, one module each; see `training/cli.py` for the protocol."""
