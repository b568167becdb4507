"""The `llt` command line and what it drives: tracking runs, the live stream, video, the demo."""
