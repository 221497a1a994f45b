"""The report's bands over the cycle (review 35525ed finding 23): intensities are >= 0 and zero for most of a
cycle, so a mean - sd band went below 0 mA; the percentile band stays within the values that occurred.
Reference: numpy's percentile definition checked by hand on a small set."""
import numpy as np

from alfs.session.report import band_stats


def test_percentile_band_never_below_zero_for_intensities():
    # five cycles of one point each: 0, 0, 0, 0, 20 mA (a channel that fired in one cycle only)
    curves = np.array([[0.0], [0.0], [0.0], [0.0], [20.0]])
    m, lo, hi = band_stats(curves, "sd")
    assert lo[0] < 0                                   # mean 4 - sd 8 = -4 mA: what the old figure drew
    med, lo, hi = band_stats(curves, "percentile")
    assert med[0] == 0.0 and lo[0] == 0.0
    assert abs(hi[0] - 12.0) < 1e-9                        # 90th percentile, linear: rank 0.9 * 4 = 3.6 -> 0 + 0.6 * 20
    assert lo.min() >= curves.min() and hi.max() <= curves.max()


def test_cycles_with_a_gap_are_left_out():
    curves = np.array([[1.0, 2.0], [np.nan, 5.0], [3.0, 4.0]])
    med, lo, hi = band_stats(curves, "percentile")
    assert np.allclose(med, [2.0, 3.0])
    assert band_stats(np.full((2, 3), np.nan)) is None
