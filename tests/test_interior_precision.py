"""benchmarks/interior_precision.py: its groupings and the phase correction, on errors whose structure is known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sg_stereo import SGConfig

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_module(REPO / "benchmarks" / "interior_precision.py", "interior_precision")


def test_quantile_groups_partition_the_pixels_in_key_order(bench):
    rng = np.random.default_rng(0)
    key = rng.uniform(0, 50, 1003)
    err = np.where(key < 10, 2.0, 0.5)  # the flattest fifth is wrong by 2 px, the rest by 0.5
    rows = bench.by_quantile(err, key, groups=5)
    assert sum(r["pixels"] for r in rows) == key.size
    assert all(a["high"] <= b["low"] for a, b in zip(rows, rows[1:]))
    assert rows[0]["bad1"] > 50 and all(r["bad1"] == 0 and r["epe"] == pytest.approx(0.5) for r in rows[2:])
    with pytest.raises(ValueError, match="same 1-D shape"):
        bench.by_quantile(err, key[:-1])


def test_phase_groups_show_pixel_locking(bench):
    gt = 8.0 + (np.arange(6400) + 0.5) * 0.005  # no pixel exactly between two bins
    locked = 4.0 * np.round((gt + 16.0) / 4.0) - 16.0  # every prediction snapped to its nearest bin centre
    rows = bench.by_phase(locked - gt, bench.phase(gt, 4.0, 16.0), 4.0, groups=8)
    mids = np.array([(r["low"] + r["high"]) / 2 for r in rows])
    expected = np.where(mids < 2.0, -mids, 4.0 - mids)  # pulled down below the midpoint, up above it
    np.testing.assert_allclose([r["signed"] for r in rows], expected, atol=0.01)
    assert sum(r["pixels"] for r in rows) == gt.size
    # an unbiased prediction has no swing
    rows = bench.by_phase(np.zeros_like(gt), bench.phase(gt, 4.0, 16.0), 4.0)
    assert all(r["signed"] == 0 for r in rows)


def test_phase_correction_removes_what_the_predicted_phase_explains_and_nothing_else(bench):
    rng = np.random.default_rng(1)
    pred_phase = rng.uniform(0, 4, 5000)
    k = np.minimum((pred_phase / 4 * 16).astype(int), 15)
    explained = np.linspace(-0.8, 0.8, 16)[k]
    np.testing.assert_allclose(bench.phase_corrected(explained, pred_phase, 4.0), 0.0, atol=1e-12)
    # locked predictions all sit at phase 0: the correction can only remove the overall mean
    gt = rng.uniform(8, 40, 5000)
    locked = 4.0 * np.round((gt + 16.0) / 4.0) - 16.0
    err = locked - gt
    corrected = bench.phase_corrected(err, bench.phase(locked, 4.0, 16.0), 4.0)
    np.testing.assert_allclose(corrected, err - err.mean(), atol=1e-9)


def test_bin_geometry_follows_the_config(bench):
    assert bench.bin_geometry(SGConfig(backbone="gwcnet-g", d_ext=16)) == (4.0, 16.0)
    assert bench.bin_geometry(SGConfig(backbone="gwcnet-g", d_ext=0, interpolation="trilinear")) == (1.0, 0.0)


def test_analyse_refuses_bad_predictions(bench):
    gt = np.full((32, 48), 20.0, np.float32)
    left = np.zeros((32, 48, 3), np.uint8)
    with pytest.raises(ValueError, match="shape"):
        bench.analyse(np.zeros((32, 40), np.float32), gt, left, 4.0, 16.0)
    bad = np.zeros_like(gt)
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        bench.analyse(bad, gt, left, 4.0, 16.0)
    out = bench.analyse(gt + 0.25, gt, left, 4.0, 16.0)  # a flat scene: every pixel is interior
    assert out["interior"]["pixels"] == gt.size and out["interior"]["epe"] == pytest.approx(0.25)
    assert out["phase_corrected_upper_bound"]["epe"] == pytest.approx(0.0, abs=1e-9)


def test_bad_threads_are_refused(bench):
    with pytest.raises(SystemExit) as e:
        bench.main(["--threads", "0"])
    assert e.value.code == 2
