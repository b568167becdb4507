"""Atomic file writes for every output of the project: a temporary file in the target's folder, then a
rename, so that a reader never sees half a file and an interrupted write leaves the old file as it was.

The temporary file comes from `tempfile.mkstemp` (mode 0600, a unique name, so two runs writing beside
each other do not collide); before the rename it gets the mode any new file would get, `0666` less the
user's umask, so outputs are as readable as the user's other files.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Iterator
from typing import IO, Any


def umask_mode(base: int = 0o666) -> int:
    """`base` less the process's umask (read without changing it for longer than the call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return base & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[pathlib.Path]:
    """For writers that want a file name (OpenCV, matplotlib): `with atomic_path(path) as tmp:` gives a
    temporary name beside `path` (ending in `path`'s suffix, or `suffix`, which those writers read the
    format from), and moves it into place with the umask's mode when the block ends without an
    exception; on one, the temporary file is removed and `path` stays as it was."""
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{p.stem}.", suffix=".tmp" + (p.suffix if suffix is None else suffix), dir=p.parent
    )
    os.close(fd)
    try:
        yield pathlib.Path(tmp)
        os.chmod(tmp, umask_mode())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """`with atomic_write(path, "w" | "wb") as f:` writes `path` atomically (see the module docstring).
    The folder is created where missing. On an exception nothing is written and the old file stays."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path, suffix="") as tmp, open(tmp, mode, **open_kwargs) as f:
        yield f
