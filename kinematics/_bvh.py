"""BVH (Biovision Hierarchy) motion capture: the reader and whole-skeleton forward kinematics (the writer is
`kinematics._bvh_write`, the Euler-angle rotations `kinematics.geometry_np`).

The reader accepts every dialect met in practice: any rotation channel order per joint, 3 or 6 (or any
subset of the six) channels per joint, End Sites, and position channels on every joint (Bandai-Namco,
some Mixamo and MotionBuilder exports), which replace that joint's OFFSET component by component. The
layout is free: tokens may be spread over lines in any way in the hierarchy; the motion section must have
one frame per line (every writer does this), so that a wrong channel count is caught on the line where it
happens instead of silently shifting every later frame.

Conventions (the ones of the format): a joint's local transform maps its coordinates to its parent's,
`p_parent = R_local @ p_joint + t_local`, with `t_local` the OFFSET (or the position channels) and
`R_local` the product of the rotation channels in the order they are listed, e.g. `Zrotation Xrotation
Yrotation` gives `R = Rz(z) @ Rx(x) @ Ry(y)` (intrinsic rotations, degrees in the file).

Batching: arrays carry frames first, `(F, J, ...)` for F frames and J joints. Everything here is numpy on
the host: files are parsed once into arrays (STYLE.md), and FK over a whole clip is a loop over joints
(parents before children) of batched matmuls, so a clip of any length costs J small products.

Why not bvhio (PyPI): checked at version 1.5.4. It hangs forever on a file truncated at a line boundary
(its line reader loops on end of file), silently ignores extra values on a frame line, raises a bare
IndexError on a short one, needs every statement on its own line, and stores poses in float32 glm objects
built one joint and frame at a time. This reader is small, vectorised over frames and tested on those
cases (tests/test_bvh.py).
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, field

import numpy as np

from .geometry_np import AXIS_INDEX, matrix_from_euler

__all__ = [
    "BvhClip",
    "BvhSkeleton",
    "bvh_forward_kinematics",
    "bvh_local_poses",
    "parse_bvh",
    "read_bvh",
]

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


@dataclass(frozen=True, eq=False)
class BvhSkeleton:
    """The hierarchy of a BVH file: joints in file order (every parent before its children).

    Attributes:
      names: (J,) joint names.
      parents: (J,) index of each joint's parent, -1 for the root(s).
      offsets: (J, 3) float64 OFFSET of each joint in its parent's frame (file units).
      end_site_parents: (E,) index of the joint that owns each End Site.
      end_site_offsets: (E, 3) float64 End Site offsets in their joint's frame.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_site_parents: tuple[int, ...] = ()
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        J = len(self.names)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        ends = np.asarray(self.end_site_offsets, dtype=np.float64).reshape(-1, 3)
        if len(self.parents) != J or offsets.shape != (J, 3):
            raise ValueError(
                f"skeleton: {J} names, {len(self.parents)} parents and offsets of shape {offsets.shape}; "
                f"expected {J} parents and offsets ({J}, 3)"
            )
        for j, p in enumerate(self.parents):
            if not -1 <= p < j:
                raise ValueError(
                    f"skeleton: joint {self.names[j]!r} has parent index {p}; parents must come first"
                )
        if len(set(self.names)) != J:
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise ValueError(f"skeleton: duplicate joint names {dup}")
        if len(self.end_site_parents) != len(ends):
            raise ValueError("skeleton: end_site_parents and end_site_offsets differ in length")
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "parents", tuple(int(p) for p in self.parents))
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_site_parents", tuple(int(p) for p in self.end_site_parents))
        object.__setattr__(self, "end_site_offsets", ends)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of a joint by name (ValueError listing the joints when absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no joint {name!r} in the skeleton; joints: {', '.join(self.names)}") from None

    def children(self, j: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == j]


@dataclass(frozen=True, eq=False)
class BvhClip:
    """A parsed BVH file: skeleton, channel layout and the raw motion table.

    Attributes:
      skeleton: the hierarchy.
      channels: per joint, the channel names in file order (e.g. `("Xposition", ..., "Yrotation")`).
      frame_time: seconds per frame, as written in the file.
      values: (F, C) float64 motion table, C = total number of channels, in file units and degrees.
      source: file name (for messages).
    """

    skeleton: BvhSkeleton
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    values: np.ndarray
    source: str = "<string>"

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        """Frame rate; `1 / frame_time` snapped to a whole number when within 0.01 % of one (0.0333333 s -> 30)."""
        fps = 1.0 / self.frame_time
        return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps

    def channel_slices(self) -> list[slice]:
        """The columns of `values` that belong to each joint."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out


# ---------------------------------------------------------------------------------------------- reading


class _Tokens:
    """Hierarchy tokens with their line numbers, for messages that point at the place in the file."""

    def __init__(self, lines: list[str], source: str) -> None:
        self.items: list[tuple[str, int]] = []
        self.line_rest: dict[int, str] = {}
        for n, line in enumerate(lines, start=1):
            for tok in line.split():
                self.items.append((tok, n))
            self.line_rest[n] = line
        self.pos = 0
        self.source = source

    def error(self, what: str, line: int | None = None) -> ValueError:
        if line is None:
            line = self.items[self.pos - 1][1] if self.pos else 1
        return ValueError(f"{self.source}:{line}: {what}")

    def next(self, expected: str = "a token") -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends in the HIERARCHY section where {expected} was expected (truncated?)")
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise self.error(f"{what}: {tok!r} is not a number", line) from None

    def rest_of_line(self, line: int) -> str:
        """The remaining tokens of `line` joined by spaces (joint names may contain spaces), `{` excluded."""
        words = []
        while (
            self.pos < len(self.items) and self.items[self.pos][1] == line and self.items[self.pos][0] != "{"
        ):
            words.append(self.items[self.pos][0])
            self.pos += 1
        return " ".join(words)


def _parse_hierarchy(tok: _Tokens):
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_parents: list[int] = []
    end_offsets: list[list[float]] = []

    def offset() -> list[float]:
        tok.expect("OFFSET")
        return [tok.number("OFFSET value") for _ in range(3)]

    def joint(parent: int, line: int) -> None:
        name = tok.rest_of_line(line)
        if not name:
            raise tok.error("joint without a name", line)
        if name in names:
            raise tok.error(f"joint name {name!r} used twice", line)
        tok.expect("{")
        index = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(offset())
        chans: tuple[str, ...] = ()
        if tok.peek() == "CHANNELS":
            tok.next()
            count_tok, count_line = tok.next("the channel count")
            try:
                count = int(count_tok)
            except ValueError:
                raise tok.error(
                    f"CHANNELS count {count_tok!r} of joint {name!r} is not an integer", count_line
                ) from None
            if not 0 <= count <= 6:
                raise tok.error(
                    f"joint {name!r} declares {count} channels; BVH joints have 0 to 6", count_line
                )
            chans = tuple(tok.next("a channel name")[0] for _ in range(count))
            for c in chans:
                if c not in ROTATION_CHANNELS + POSITION_CHANNELS:
                    raise tok.error(
                        f"joint {name!r}: unknown channel {c!r} (CHANNELS {count} declares {count} names; "
                        f"valid ones are {', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)})",
                        count_line,
                    )
            if len(set(chans)) != len(chans):
                raise tok.error(f"joint {name!r} lists a channel twice: {' '.join(chans)}", count_line)
        channels.append(chans)
        while True:
            word, wline = tok.next("JOINT, End Site or '}'")
            if word == "JOINT":
                joint(index, wline)
            elif word == "End":
                site, sline = tok.next("'Site'")
                if site != "Site":
                    raise tok.error(f"expected 'End Site', found 'End {site}'", sline)
                tok.expect("{")
                end_parents.append(index)
                end_offsets.append(offset())
                tok.expect("}")
            elif word == "}":
                return
            else:
                raise tok.error(f"in joint {name!r}: expected JOINT, End Site or '}}', found {word!r}", wline)

    tok.expect("HIERARCHY")
    word, line = tok.next("ROOT")
    if word != "ROOT":
        raise tok.error(f"expected ROOT after HIERARCHY, found {word!r}", line)
    joint(-1, line)
    # Several roots are legal (rare); each one is parsed the same way.
    while tok.peek() == "ROOT":
        _, line = tok.next()
        joint(-1, line)
    skeleton = BvhSkeleton(
        tuple(names),
        tuple(parents),
        np.asarray(offsets),
        tuple(end_parents),
        np.asarray(end_offsets).reshape(-1, 3),
    )
    return skeleton, tuple(channels)


def parse_bvh(text: str, source: str = "<string>") -> BvhClip:
    """Parse the text of a BVH file. Errors are ValueError naming `source`, the line and what is wrong."""
    lines = text.splitlines()
    motion_line = None
    for n, line in enumerate(lines):
        if line.split()[:1] == ["MOTION"]:
            motion_line = n
            break
    if motion_line is None:
        if not any(line.strip() for line in lines):
            raise ValueError(f"{source}: empty file")
        raise ValueError(f"{source}: no MOTION section (the file is truncated or not a BVH file)")
    tok = _Tokens(lines[:motion_line], source)
    if tok.peek() != "HIERARCHY":
        first = tok.peek()
        raise ValueError(f"{source}:1: expected 'HIERARCHY' at the start of the file, found {first!r}")
    skeleton, channels = _parse_hierarchy(tok)
    if tok.peek() is not None:
        word, wline = tok.next()
        raise ValueError(f"{source}:{wline}: unexpected {word!r} after the last joint's closing brace")
    num_channels = sum(len(c) for c in channels)

    # MOTION header: "Frames: N" and "Frame Time: t" (tokens may share lines with MOTION).
    # Find the header tokens regardless of how they are split over lines.
    words: list[str] = []
    n_header_lines = 0
    while motion_line + n_header_lines < len(lines):
        words.extend(lines[motion_line + n_header_lines].split())
        n_header_lines += 1
        if "Time:" in words and words.index("Time:") + 1 < len(words):
            break
    else:
        raise ValueError(
            f"{source}:{motion_line + 1}: MOTION section without 'Frames:' and 'Frame Time:' (truncated?)"
        )
    try:
        frames_at = words.index("Frames:")
        n_frames = int(words[frames_at + 1])
        time_at = words.index("Time:")
        if words[time_at - 1] != "Frame":
            raise ValueError
        frame_time = float(words[time_at + 1])
    except (ValueError, IndexError):
        raise ValueError(
            f"{source}:{motion_line + 1}: the MOTION header must read 'Frames: N' then 'Frame Time: SECONDS', "
            f"found {' '.join(words)!r}"
        ) from None
    if n_frames < 0:
        raise ValueError(f"{source}: 'Frames: {n_frames}' is negative")
    if not frame_time > 0 or not np.isfinite(frame_time):
        raise ValueError(f"{source}: 'Frame Time: {frame_time}' must be a positive number of seconds")
    first_data = motion_line + n_header_lines
    data_lines = [
        (n, line) for n, line in enumerate(lines[first_data:], start=first_data + 1) if line.strip()
    ]
    values = _parse_motion(data_lines, n_frames, num_channels, source)
    return BvhClip(skeleton, channels, frame_time, values, source)


def _parse_motion(
    data_lines: list[tuple[int, str]], n_frames: int, num_channels: int, source: str
) -> np.ndarray:
    if len(data_lines) > n_frames:
        n, _ = data_lines[n_frames]
        raise ValueError(
            f"{source}:{n}: the file has {len(data_lines)} frame lines but its header says 'Frames: {n_frames}'"
        )
    tokens = [line.split() for _, line in data_lines]
    counts = np.fromiter((len(t) for t in tokens), dtype=np.int64, count=len(tokens))
    bad = np.flatnonzero(counts != num_channels)
    if len(bad):
        k = int(bad[0])
        n = data_lines[k][0]
        if k == len(tokens) - 1 and counts[k] < num_channels:
            raise ValueError(
                f"{source}:{n}: truncated: frame {k + 1} of {n_frames} has {counts[k]} of {num_channels} values"
            )
        raise ValueError(
            f"{source}:{n}: frame {k + 1} has {counts[k]} values but the hierarchy declares {num_channels} channels"
        )
    if len(data_lines) < n_frames:
        where = f"{source}:{data_lines[-1][0]}" if data_lines else source
        raise ValueError(
            f"{where}: truncated: the header says 'Frames: {n_frames}' but only {len(data_lines)} frames follow"
        )
    try:
        values = np.array([v for t in tokens for v in t], dtype=np.float64).reshape(n_frames, num_channels)
    except ValueError:
        for k, t in enumerate(tokens):
            for v in t:
                try:
                    float(v)
                except ValueError:
                    raise ValueError(
                        f"{source}:{data_lines[k][0]}: frame {k + 1}: {v!r} is not a number"
                    ) from None
        raise
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise ValueError(f"{source}:{data_lines[k][0]}: frame {k + 1} holds a non-finite value (nan or inf)")
    return values


def read_bvh(path: str | os.PathLike) -> BvhClip:
    """Read a BVH file. FileNotFoundError if absent; ValueError naming the file and line when malformed."""
    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")  # -sig: drop a byte-order mark
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a BVH file") from None
    return parse_bvh(text, source=str(path))


# ------------------------------------------------------------------------------------- forward kinematics


def bvh_local_poses(clip: BvhClip) -> tuple[np.ndarray, np.ndarray]:
    """Every joint's local rotation and translation in every frame.

    Position channels replace the matching OFFSET component; rotation channels compose in file order.
    Returns: rotations (F, J, 3, 3) and translations (F, J, 3) in file units.
    """
    skel = clip.skeleton
    F, J = clip.num_frames, skel.num_joints
    rotations = np.broadcast_to(np.eye(3), (F, J, 3, 3)).copy()
    translations = np.broadcast_to(skel.offsets, (F, J, 3)).copy()
    for j, (chans, cols) in enumerate(zip(clip.channels, clip.channel_slices(), strict=True)):
        block = clip.values[:, cols]
        order = ""
        rot_cols = []
        for c, name in enumerate(chans):
            if name in POSITION_CHANNELS:
                translations[:, j, AXIS_INDEX[name[0]]] = block[:, c]
            else:
                order += name[0]
                rot_cols.append(c)
        if order:
            rotations[:, j] = matrix_from_euler(block[:, rot_cols], order)
    return rotations, translations


def bvh_forward_kinematics(
    skeleton: BvhSkeleton, rotations: np.ndarray, translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World (file-frame) transforms of every joint and positions of every End Site.

    Args:
      skeleton: the hierarchy (parents, End Sites).
      rotations: (F, J, 3, 3) local rotations; translations: (F, J, 3) local translations
        (as from `bvh_local_poses`, or resampled versions of them).

    Returns:
      T_file_joint (F, J, 4, 4) and p_file_end_site (F, E, 3).
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    F, J = rotations.shape[:2]
    if rotations.shape != (F, J, 3, 3) or translations.shape != (F, J, 3) or J != skeleton.num_joints:
        raise ValueError(
            f"bvh_forward_kinematics: rotations {rotations.shape} and translations {translations.shape} "
            f"do not match a skeleton of {skeleton.num_joints} joints"
        )
    R_world = np.empty_like(rotations)
    p_world = np.empty_like(translations)
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            R_world[:, j] = rotations[:, j]
            p_world[:, j] = translations[:, j]
        else:
            R_world[:, j] = R_world[:, p] @ rotations[:, j]
            p_world[:, j] = p_world[:, p] + np.einsum("fab,fb->fa", R_world[:, p], translations[:, j])
    T = np.zeros((F, J, 4, 4))
    T[..., :3, :3] = R_world
    T[..., :3, 3] = p_world
    T[..., 3, 3] = 1.0
    ends = np.asarray(skeleton.end_site_parents, dtype=np.int64)
    p_end = p_world[:, ends] + np.einsum("feab,eb->fea", R_world[:, ends], skeleton.end_site_offsets)
    return T, p_end
