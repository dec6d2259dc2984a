"""What the real releases name: MS2's and ViViD's split lists, sequences and conditions.

Plain data, no I/O and no torch: the loaders (``cops.data.ms2``, ``cops.data.vivid``, which
re-export these names) and the synthetic writer (``cops.data.synth``, whose second writer
process should start in a blink) share them.
"""

from __future__ import annotations

import re

__all__ = [
    "MS2_LIST_FILES",
    "MS2_SEQUENCES",
    "VIVID_LISTS",
    "VIVID_SEQUENCES",
    "ms2_condition",
    "vivid_condition",
]

#: Split -> list file at the root (the rainy list's name differs from its split key).
MS2_LIST_FILES = {
    "train": "train_list.txt",
    "val": "val_list.txt",
    "test_day": "test_day_list.txt",
    "test_night": "test_night_list.txt",
    "test_rain": "test_rainy_list.txt",
}
#: The official split lists (repo HEAD 0bb0fc1; `_2021-08-13-15-42-41` removed in Jan 2024).
MS2_SEQUENCES: dict[str, tuple[str, ...]] = {
    "train": (
        "_2021-08-06-10-59-33",
        "_2021-08-06-11-37-46",
        "_2021-08-06-17-21-04",
        "_2021-08-06-17-44-55",
        "_2021-08-13-16-50-57",
        "_2021-08-13-17-06-04",
        "_2021-08-13-21-36-10",
        "_2021-08-13-22-36-41",
    ),
    "val": ("_2021-08-13-16-08-46", "_2021-08-13-16-14-48", "_2021-08-13-21-58-13"),
    "test_day": ("_2021-08-06-11-23-45", "_2021-08-13-15-46-56", "_2021-08-13-16-31-10"),
    "test_night": ("_2021-08-13-21-18-04", "_2021-08-13-22-03-03", "_2021-08-13-22-16-02"),
    "test_rain": ("_2021-08-06-16-19-00", "_2021-08-06-16-45-28", "_2021-08-06-16-59-13"),
}
_TEST_CONDITION = {"test_day": "day", "test_night": "night", "test_rain": "rain"}
_STAMP = re.compile(r"_(\d{4})-(\d{2})-(\d{2})-(\d{2})-\d{2}-\d{2}$")


def ms2_condition(sequence: str, split: str) -> str:
    """day, night or rain for a sequence.

    Test splits name their condition. Train and val sequences carry none in the release; we
    infer it from the capture time in the name (inferred, not official): the 2021-08-06
    afternoon drives from 16:00 to 19:00 are the rainy ones (the rainy test set is 16:19-16:59
    that day), 19:00-06:00 is night, anything else is day.
    """
    if split in _TEST_CONDITION:
        return _TEST_CONDITION[split]
    m = _STAMP.search(sequence)
    if m is None:
        return "day"
    day, hour = f"{m[1]}-{m[2]}-{m[3]}", int(m[4])
    if day == "2021-08-06" and 16 <= hour < 19:
        return "rain"
    return "night" if hour >= 19 or hour < 6 else "day"


#: The indoor split groups (the spelling "aggresive" is the dataset's).
VIVID_SEQUENCES: dict[str, tuple[str, ...]] = {
    "train": (
        "indoor_aggresive_global",
        "indoor_unstable_local",
        "indoor_robust_global",
        "indoor_robust_local",
        "indoor_unstable_global",
    ),
    "val": ("indoor_robust_dark", "indoor_aggresive_local"),
    "test_bright": ("indoor_aggresive_local", "indoor_robust_varying_well_lit"),
    "test_dark": ("indoor_robust_dark", "indoor_unstable_dark", "indoor_aggresive_dark"),
}
#: The split files of the preparation script -> the sequences they list, in order.
VIVID_LISTS: dict[str, tuple[str, ...]] = {
    "train_indoor.txt": VIVID_SEQUENCES["train"],
    "val_indoor.txt": VIVID_SEQUENCES["val"],
    "test_indoor.txt": (
        "indoor_robust_dark",
        "indoor_robust_varying",
        "indoor_aggresive_dark",
        "indoor_unstable_dark",
        "indoor_aggresive_local",
    ),
    "train_outdoor.txt": ("outdoor_robust_day1", "outdoor_robust_day2"),
    "val_outdoor.txt": ("outdoor_robust_night1",),
    "test_outdoor.txt": ("outdoor_robust_night1", "outdoor_robust_night2"),
}


def vivid_condition(sequence: str) -> str:
    """``dark`` for the low-light sequences, ``bright`` for the rest."""
    return "dark" if sequence.endswith("_dark") else "bright"
