"""train/gpt_data.spread: the GPT's evaluation sets keep at most a fixed number of caption rows, spread evenly."""

import numpy as np

from train import gpt_data


def _rows(count):
    return {"ids": np.arange(count * 3, dtype=np.int32).reshape(count, 3), "length": np.arange(count, dtype=np.int32),
            "has_end": np.ones(count, bool), "caption": np.array([f"caption {i}" for i in range(count)])}


def test_a_set_within_the_limit_is_unchanged():
    rows = _rows(5)
    assert gpt_data.spread(rows, 5) is rows


def test_a_larger_set_keeps_evenly_spaced_rows_from_first_to_last():
    kept = gpt_data.spread(_rows(101), 5)
    assert kept["length"].tolist() == [0, 25, 50, 75, 100]
    assert kept["caption"].tolist() == [f"caption {i}" for i in (0, 25, 50, 75, 100)]
    assert kept["ids"][1].tolist() == [75, 76, 77]  # every field keeps the same rows
