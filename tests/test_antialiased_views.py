"""benchmarks/antialiased_views.py: the three versions of one rendered pair share the scene and differ at edges."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sg_stereo.data.synthetic import render_pair

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_module(REPO / "benchmarks" / "antialiased_views.py", "antialiased_views")


def test_point_views_are_the_middle_samples_and_area_views_the_block_means(bench):
    pair = render_pair(48, 96, max_disp=24, seed=[424242, 0], photometric=False, generator_version="3")
    views = bench.views_of(pair, 3, (16, 32))
    assert set(views) == {"point", "area", "point+blur"}
    for left, right in views.values():
        assert left.shape == right.shape == (16, 32, 3) and left.dtype == np.uint8
    np.testing.assert_array_equal(views["point"][0], pair.left[1::3, 1::3])
    blocks = pair.left.reshape(16, 3, 32, 3, 3).astype(np.float64).mean(axis=(1, 3))
    assert np.abs(views["area"][0].astype(np.float64) - blocks).max() <= 1.0  # uint8 rounding
    # where a block holds one colour both agree; at an edge the area view mixes the surfaces, the point view does not
    flat = (pair.left.reshape(16, 3, 32, 3, 3).max(axis=(1, 3)) == pair.left.reshape(16, 3, 32, 3, 3).min(axis=(1, 3))).all(-1)
    assert flat.any() and (~flat).any()
    np.testing.assert_array_equal(views["area"][0][flat], views["point"][0][flat])
    assert (views["area"][0][~flat] != views["point"][0][~flat]).any()


@pytest.mark.parametrize("argv, message", [(["--factor", "2"], "odd"), (["--pairs", "0"], "--pairs"),
                                           (["--height", "100"], "multiples of 16")])
def test_bad_options_are_refused(bench, argv, message, capsys):
    with pytest.raises(SystemExit):
        bench.parse_args(argv)
    assert message in capsys.readouterr().err
