"""Simulator, sessions, training, evaluation and the `llt` command line."""
