"""IP-Basic and LRRU's outlier removal against cases worked out by hand.

In the inverted domain (v = 100 - d) the 1-row and 1-column cases reduce to 1-D filters: the
5x5 kernels see only the row (OpenCV's dilation border is -inf, the median's is replicate,
and a 1-pixel reflect-101 border repeats the row), so every number below can be checked on
paper with |dx| <= 2 windows and the binomial [1, 4, 6, 4, 1] / 16 blur.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cops.networks.ip_basic import (
    DIAMOND_KERNEL_5,
    DIAMOND_KERNEL_7,
    DIAMOND_KERNEL_13,
    FULL_KERNEL_5,
    fill_in_fast,
    fill_remaining_holes,
    outlier_removal,
)


def test_kernels_are_ip_basics() -> None:
    assert DIAMOND_KERNEL_5.tolist() == [
        [0, 0, 1, 0, 0],
        [0, 1, 1, 1, 0],
        [1, 1, 1, 1, 1],
        [0, 1, 1, 1, 0],
        [0, 0, 1, 0, 0],
    ]
    assert DIAMOND_KERNEL_7.sum() == 25 and DIAMOND_KERNEL_13.sum() == 85
    assert DIAMOND_KERNEL_13[0].tolist() == [0] * 6 + [1] + [0] * 6


def test_single_point_fills_the_whole_image_with_its_depth() -> None:
    # 7x7 fill, then the 31x31 large fill reaches every pixel of a 20x20 image from the centre;
    # median and blur of a constant map are the identity.
    depth = np.zeros((20, 20))
    depth[10, 10] = 7.5
    out = fill_in_fast(depth)
    assert out.dtype == np.float32 and out.shape == (20, 20)
    np.testing.assert_array_equal(out, np.full((20, 20), 7.5, np.float32))


def test_two_points_in_a_row_nearer_wins_then_binomial_blur() -> None:
    # Inverted: x2 = 90 (10 m), x6 = 70 (30 m). Diamond dilation: x0..4 = 90 (x4 is 2 px
    # from both: the near surface wins), x5..8 = 70, x9 empty; closing fills x9 with 70. The
    # median keeps the step; the blur gives x3 = (90+4*90+6*90+4*90+70)/16 = 88.75, x4 = 83.75,
    # x5 = 76.25, x6 = 71.25; inverted back below.
    depth = np.zeros((1, 10), np.float32)
    depth[0, 2], depth[0, 6] = 10.0, 30.0
    expected = [10, 10, 10, 11.25, 16.25, 23.75, 28.75, 30, 30, 30]
    np.testing.assert_allclose(fill_in_fast(depth)[0], expected, atol=1e-5)


def test_column_extrapolation_copies_the_top_value_up() -> None:
    # Points at rows 30 (20 m, v = 80) and 50 (10 m, v = 90) of a 60x1 column. Dilation +
    # closing give rows 28..32 and 48..52; the 7x7 fill grows them to 25..35 and 45..55. The
    # top value (80) goes up to row 0; the 31x31 fill gives rows 36..44 and 56..59 the nearer
    # 90. The blur then smooths the step at 35/36: v = 80.625, 83.125, 86.875, 89.375.
    depth = np.zeros((60, 1), np.float32)
    depth[30, 0], depth[50, 0] = 20.0, 10.0
    expected = np.array([20.0] * 34 + [19.375, 16.875, 13.125, 10.625] + [10.0] * 22)
    np.testing.assert_allclose(fill_in_fast(depth)[:, 0], expected, atol=1e-5)

    # Without extrapolation (Ku's original skips the large fill too) the column keeps its
    # holes, and the blur mixes their zeros into the band edges: row 25 is
    # 100 - (6*80 + 4*80 + 80)/16 = 45, row 26 is 100 - (0 + 15*80)/16 = 25.
    bare = fill_in_fast(depth, extrapolate=False, fill_holes=False)[:, 0]
    assert (bare[:25] == 0).all() and (bare[36:45] == 0).all() and (bare[56:] == 0).all()
    np.testing.assert_allclose(bare[25:28], [45.0, 25.0, 20.0], atol=1e-5)
    np.testing.assert_allclose(bare[45:48], [38.125, 15.625, 10.0], atol=1e-5)


def test_remaining_holes_take_the_ring_mean_over_their_7x7_dilation() -> None:
    # 30x30: 4 m left of column 15, 6 m from it on; a 4x4 hole at rows 13..16, cols 12..15.
    # 7x7 dilation: rows 10..19 x cols 9..18 (100 px); 13x13: rows 7..22 x cols 6..21.
    # Ring: 84 px at 4 m (cols 6..14) and 72 px at 6 m (cols 15..21) -> mean 768 / 156.
    depth = np.where(np.arange(30)[None, :] < 15, 4.0, 6.0) * np.ones((30, 1))
    depth[13:17, 12:16] = 0.0
    before = depth.copy()
    out = fill_remaining_holes(depth)
    np.testing.assert_array_equal(depth, before)  # input untouched
    inner = np.zeros((30, 30), bool)
    inner[10:20, 9:19] = True
    np.testing.assert_allclose(out[inner], 768 / 156, rtol=1e-6)
    np.testing.assert_array_equal(out[~inner], depth[~inner])


def test_diagonal_holes_are_separate_components_filled_in_order() -> None:
    # Single-pixel holes at (20, 20) and (21, 21) touch only diagonally: two 4-connected
    # components, labelled in raster order. A 9 m band at cols >= 27 reaches only the second
    # one's ring (cols 15..27), not the first's (cols 14..26).
    depth = np.full((40, 40), 5.0)
    depth[20, 20] = depth[21, 21] = 0.0
    depth[:, 27:] = 9.0
    out = fill_remaining_holes(depth)
    # Hole 1 writes 5 m over rows/cols 17..23. Hole 2's ring (13x13 minus 7x7 around (21, 21):
    # 120 px) then holds 13 px at 9 m (col 27, rows 15..27) and 107 at 5 m (some of them from
    # hole 1's fill), and its 7x7 (rows/cols 18..24) takes (107*5 + 13*9) / 120, overwriting
    # part of hole 1's fill: the later component sees the earlier one, as in LRRU.
    ring_mean = (107 * 5 + 13 * 9) / 120
    assert out[17, 17] == pytest.approx(5.0) and out[23, 17] == pytest.approx(5.0)
    np.testing.assert_allclose(out[18:25, 18:25], ring_mean, rtol=1e-6)
    assert (out > 0).all()


def test_empty_map_stays_empty() -> None:
    np.testing.assert_array_equal(fill_in_fast(np.zeros((8, 12))), np.zeros((8, 12)))


def _binomial_blur(x: np.ndarray) -> np.ndarray:
    """[1, 4, 6, 4, 1] / 16 in both directions, reflect-101 borders (numpy's 'reflect')."""
    k = np.array([1, 4, 6, 4, 1], np.float64) / 16
    p = np.pad(x.astype(np.float64), 2, mode="reflect")
    rows = sum(k[i] * p[:, i : i + x.shape[1]] for i in range(5))
    return sum(k[i] * rows[i : i + x.shape[0], :] for i in range(5))


def test_dense_input_is_unchanged_up_to_the_filters() -> None:
    # A constant dense map is a fixed point of every step: output == input exactly.
    flat = np.full((16, 24), 12.5)
    np.testing.assert_array_equal(fill_in_fast(flat), flat.astype(np.float32))

    # A structured dense map: none of the fill steps act (extrapolation, large fill and hole
    # fill change nothing), so the output is exactly invert -> dilate -> close -> median ->
    # binomial blur -> invert, with the blur the fixed 5-tap kernel (not sigma = 1.1).
    rng = np.random.default_rng(0)
    dense = 5.0 + 40.0 * rng.random((24, 32))
    before = dense.copy()
    out = fill_in_fast(dense)
    np.testing.assert_array_equal(dense, before)  # input untouched
    for kwargs in ({"extrapolate": False}, {"fill_holes": False}):
        np.testing.assert_array_equal(fill_in_fast(dense, **kwargs), out)  # type: ignore[arg-type]
    v = (100.0 - dense).astype(np.float32)
    v = cv2.dilate(v, DIAMOND_KERNEL_5)
    v = cv2.morphologyEx(v, cv2.MORPH_CLOSE, FULL_KERNEL_5)
    v = cv2.medianBlur(v, 5)
    np.testing.assert_allclose(out, 100.0 - _binomial_blur(v), atol=1e-4)
    sigma_blur = cv2.GaussianBlur(v.astype(np.float64), (5, 5), 1.1)
    assert np.abs(out - (100.0 - sigma_blur)).max() > 1e-2  # the check can tell them apart


def test_input_is_never_modified() -> None:
    rng = np.random.default_rng(1)
    sparse = (rng.random((32, 48)) < 0.1) * (3.0 + 30.0 * rng.random((32, 48)))
    sparse = sparse.astype(np.float32)
    before = sparse.copy()
    fill_in_fast(sparse)
    fill_in_fast(sparse, blur_type="bilateral")
    outlier_removal(sparse)
    np.testing.assert_array_equal(sparse, before)


def test_outlier_removal_drops_points_behind_their_neighbours() -> None:
    # A wall of points at 10 m every 2 px. One point is 15 m (seen through a gap: its
    # DIAMOND_7 window holds 4 wall points, mean 11, and 15 - 11 > 1 m) and one is 7 m (in
    # front: kept). The wall points next to either stay (10 - 11 < 0; 10 - 9.4 = 0.6 < 1).
    depth = np.zeros((41, 41), np.float32)
    depth[10:31:2, 10:31:2] = 10.0
    depth[20, 20] = 15.0
    depth[24, 24] = 7.0
    out = outlier_removal(depth)
    expected = depth.copy()
    expected[20, 20] = 0.0
    np.testing.assert_array_equal(out, expected)


def test_outlier_removal_two_points() -> None:
    # Two points 1 px apart: in every diamond window the mean is (a + b) / 2, so the farther
    # one is dropped iff b - (a + b) / 2 = (b - a) / 2 > 1 m.
    depth = np.zeros((30, 30), np.float32)
    depth[15, 15], depth[15, 16] = 10.0, 12.5  # (b - a) / 2 = 1.25 -> removed
    out = outlier_removal(depth)
    assert out[15, 15] == 10.0 and out[15, 16] == 0.0
    depth[15, 16] = 11.9  # 0.95 -> kept
    np.testing.assert_array_equal(outlier_removal(depth), depth)
    single = np.zeros((30, 30), np.float32)
    single[3, 4] = 42.0  # alone: its own mean, never an outlier
    np.testing.assert_array_equal(outlier_removal(single), single)


def test_bad_shape_is_rejected_with_the_shape() -> None:
    with pytest.raises(ValueError, match=r"expected an \(H, W\) depth map.*\(1, 4, 4\)"):
        fill_in_fast(np.zeros((1, 4, 4)))
    with pytest.raises(ValueError, match="blur_type"):
        fill_in_fast(np.zeros((4, 4)), blur_type="box")  # type: ignore[arg-type]
