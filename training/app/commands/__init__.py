"""Subcommands of `llt`, one module each; see `training/app/cli.py` for the protocol."""
