"""The real-data split of `../shared/data/bandai-walk`: which clips train, which test (docs/bvh.md).

The clips are named `dataset-2_{content}_{style}_{NNN}.bvh`: content `walk`, `walk-turn-left` or
`walk-turn-right`; style `normal`, `active`, `feminine` or `masculine`; NNN numbers the clips of one
content and style from 001 without gaps. The rule, stratified by content and style because each
(content, style) pair is numbered on its own:

    a clip is a TEST clip when its number is a multiple of 5 (005, 010, 015, ...); every other is TRAIN.

So every content x style cell puts a fifth of its clips (rounded down) into the test set, spread over the
whole recording order rather than a block at the end (the last clips of some cells are the unusual
turn-arounds listed in section 4 of `../shared/data/bandai-walk/GAIT-STATS.md`, and a block would put them
all on one side). docs/bvh.md tabulates the clips per cell and side. The rule uses nothing but the name, so
it is deterministic, needs no file of its own, and a clip keeps its side when clips are added.

Caveat: neighbouring clips of one cell were probably cut from the same take by the same actor, so test
clips have close relatives in the training set; figures on this split measure generalisation to new
walks of known people and styles, not to new people.
"""

from __future__ import annotations

import pathlib
import re
from collections.abc import Iterable

CONTENTS = ("walk", "walk-turn-left", "walk-turn-right")
STYLES = ("normal", "active", "feminine", "masculine")
TEST_EVERY = 5
_NAME = re.compile(
    r"^dataset-2_(?P<content>walk(?:-turn-left|-turn-right)?)_(?P<style>[a-z]+)_(?P<number>\d+)$"
)


def parse_clip_name(name: str | pathlib.Path) -> tuple[str, str, int]:
    """(content, style, number) of a bandai-walk clip from its file name (or a session named after it)."""
    stem = pathlib.Path(name).name
    stem = re.sub(r"\.(bvh|npz)$", "", stem, flags=re.IGNORECASE)
    m = _NAME.match(stem)
    if not m or m.group("style") not in STYLES:
        raise ValueError(
            f"{name}: not a bandai-walk clip name (expected dataset-2_{{{'|'.join(CONTENTS)}}}_"
            f"{{{'|'.join(STYLES)}}}_NNN.bvh)"
        )
    return m.group("content"), m.group("style"), int(m.group("number"))


def split_of(name: str | pathlib.Path) -> str:
    """'train' or 'test' for one clip (see the module docstring for the rule)."""
    _, _, number = parse_clip_name(name)
    return "test" if number % TEST_EVERY == 0 else "train"


def split_clips(names: Iterable[str | pathlib.Path]) -> dict[str, list[str | pathlib.Path]]:
    """Sort clips into {'train': [...], 'test': [...]}, each sorted by name; ValueError on a foreign name."""
    out: dict[str, list[str | pathlib.Path]] = {"train": [], "test": []}
    for name in sorted(names, key=lambda n: pathlib.Path(n).name):
        out[split_of(name)].append(name)
    return out


def split_table(names: Iterable[str | pathlib.Path]) -> dict[tuple[str, str], dict[str, int]]:
    """Clip counts per (content, style) cell and side: {(content, style): {'train': n, 'test': m}}."""
    table: dict[tuple[str, str], dict[str, int]] = {}
    for name in names:
        content, style, _ = parse_clip_name(name)
        cell = table.setdefault((content, style), {"train": 0, "test": 0})
        cell[split_of(name)] += 1
    return dict(sorted(table.items()))
