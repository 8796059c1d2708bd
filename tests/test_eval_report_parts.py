"""The eval report's small parts: the GIF grid's case choice, the plots' bins, the body-fidelity rows and table."""

import math
import types

import numpy as np

from t2mjax.evaluation import body_eval, gif_grid, plots


def test_the_gif_grid_picks_one_case_per_content_in_case_order():
    cases = [types.SimpleNamespace(id=f"case{i}", clip=clip) for i, clip in enumerate("aabcbd")]
    labels = {"a": ("walk", "normal"), "b": ("run", "normal"), "c": ("walk", "elderly"), "d": ("wave", "normal")}
    assert gif_grid.pick_cases(cases, labels, 3) == ["case0", "case2", "case5"]
    assert gif_grid.pick_cases(cases, labels, 1) == ["case0"]
    assert gif_grid.pick_cases(cases, labels, 0) == []


def test_binned_means_average_within_each_bin_and_skip_empty_ones():
    counts = [1, 1, 2, 3, 4, 40]
    values = [1.0, 3.0, 5.0, 6.0, 8.0, 10.0]
    centres, means = plots.binned_means(counts, values)
    # bins [1,2), [2,3), [3,5), [33,65): the others hold no case
    np.testing.assert_allclose(means, [2.0, 5.0, 7.0, 10.0])
    np.testing.assert_allclose(centres, [1.0, 2.0, math.sqrt(3 * 4), math.sqrt(33 * 64)])


def test_rows_json_and_table_show_a_metric_not_scored():
    rows = {"gt": {"cases": 4, "content_accuracy": body_eval.NOT_SCORED, "style_accuracy": 0.5, "fid": 1.234,
                   "diversity": 2.0, "multimodality": body_eval.NOT_SCORED}}
    assert body_eval.rows_json(rows)["gt"]["content_accuracy"] is None
    assert body_eval.rows_json(rows)["gt"]["fid"] == 1.234
    header, rule, line = body_eval.body_table(rows)
    assert header.startswith("| system | motions | content acc | style acc | FID")
    assert rule.count("|") == len(body_eval.METRICS) + 3
    assert line == "| gt | 4 | – | 0.500 | 1.23 | 2.00 | – |"
