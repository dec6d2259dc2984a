"""Panels for people: a depth colour scale that matches the depth tiles, captions that fit."""

from __future__ import annotations

import numpy as np

from cops.viz import colorize_depth, depth_colorbar, labelled_panel, titled


def test_the_colour_bar_is_the_depth_tiles_scale() -> None:
    bar = depth_colorbar(200, max_depth=80.0)
    assert bar.shape == (38, 200, 3) and bar.dtype == np.uint8
    ramp = colorize_depth(np.linspace(1e-3, 80.0, 200)[None, :], max_depth=80.0)[0]
    assert np.abs(bar[0].astype(int) - ramp.astype(int)).max() <= 12  # same colour per depth


def test_a_panel_ends_with_its_scale_and_long_captions_fit() -> None:
    tile = np.zeros((8, 16, 3), np.uint8)
    label = "image, day: _2021-08-06-11-23-45/000000123 " * 2  # wider than the tile
    plain = labelled_panel([tile], [label])
    scaled = labelled_panel([tile], [label], colorbar=(0.0, 80.0))
    assert plain.shape[1] == scaled.shape[1] == 320  # upscaled to the minimum width
    assert scaled.shape[0] == plain.shape[0] + 22 + 38  # a caption, then the bar
    assert plain[:22, -8:].max() <= 32  # the caption stops before the right edge
    assert titled(plain, "n=45").shape[0] == plain.shape[0] + 30


def test_a_long_title_wraps_and_nothing_of_it_is_cut() -> None:
    panel = np.zeros((40, 320, 3), np.uint8)
    title = "loss.contrastive.enabled=True loss.contrastive.n=90 psi_max=30 s2 (trial 17)"
    out = titled(panel, title)
    bar = out[: out.shape[0] - panel.shape[0]]
    assert bar.shape[0] > 30  # more than one line
    assert bar[:, -6:].max() <= 16  # no text reaches the right edge
    # Every line carries text: the title was split, not dropped.
    lines = [bar[30 + 22 * (i - 1) : 30 + 22 * i] if i else bar[:30] for i in range(len(bar) // 22)]
    assert all(line.max() > 16 for line in lines)
