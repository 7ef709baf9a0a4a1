"""The numpy rasterizer and query prior follow docs/client.md (the same cases as the Rust
core's unit tests), so training priors are what vehicles build."""

import numpy as np

from hrmapnet.raster import query_prior, rasterize


def test_a_line_along_the_heading_covers_four_columns():
    r = rasterize([(0, np.array([[-40.0, 0.0], [40.0, 0.0]]))])
    cols = np.flatnonzero(r[0].any(axis=0))
    assert cols.tolist() == [48, 49, 50, 51] and r[0].sum() == 800 and r[1:].sum() == 0


def test_a_crossing_is_filled():
    r = rasterize([(1, np.array([[25.0, -5.0], [35.0, -5.0], [35.0, 5.0], [25.0, 5.0]]))])
    assert r[1, 0, 50] == 1 and r[1, 17, 50] == 1 and r[1, 18, 50] == 0


def test_query_prior_takes_even_rows_and_columns():
    local = np.zeros((3, 200, 100), np.uint8)
    local[0, 2, 4] = 1
    local[2, 198, 98] = 1
    local[1, 3, 3] = 1
    pos, label, mask = query_prior(local)
    assert pos[:3].tolist() == [52, 4999, -1]
    assert label[:2].tolist() == [[1, 0, 0], [0, 0, 1]]
    assert mask.sum() == 2
