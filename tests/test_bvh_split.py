"""The real-data split of bandai-walk (training/data/split.py): deterministic, stratified, documented."""

from __future__ import annotations

import pytest

from training.data.split import CONTENTS, STYLES, parse_clip_name, split_clips, split_of, split_table


def test_rule_is_every_fifth_clip_of_each_cell():
    assert split_of("dataset-2_walk_normal_005.bvh") == "test"
    assert split_of("dataset-2_walk-turn-left_active_010") == "test"
    assert split_of("/x/dataset-2_walk-turn-right_feminine_011.npz") == "train"
    assert parse_clip_name("dataset-2_walk-turn-right_masculine_033.bvh") == (
        "walk-turn-right",
        "masculine",
        33,
    )


def test_foreign_names_are_rejected_with_the_expected_pattern():
    with pytest.raises(ValueError, match="not a bandai-walk clip name"):
        split_of("take_01.bvh")
    with pytest.raises(ValueError, match="not a bandai-walk clip name"):
        split_of("dataset-2_walk_sleepy_001.bvh")


def test_synthetic_cells_split_one_in_five_and_are_order_independent():
    names = [f"dataset-2_{c}_{s}_{n:03d}.bvh" for c in CONTENTS for s in STYLES for n in range(1, 31)]
    split = split_clips(reversed(names))
    assert len(split["test"]) == 12 * 6 and len(split["train"]) == 12 * 24
    assert split == split_clips(names)
    assert all(cell == {"train": 24, "test": 6} for cell in split_table(names).values())


def test_the_shared_clips_split_308_to_73_with_test_clips_in_every_cell(shared_data):
    names = sorted((shared_data / "bandai-walk").glob("*.bvh"))
    assert len(names) == 381
    split = split_clips(names)
    assert (len(split["train"]), len(split["test"])) == (308, 73)
    table = split_table(names)
    assert len(table) == 12 and all(cell["test"] >= 4 for cell in table.values())
