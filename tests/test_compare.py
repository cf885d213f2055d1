"""compare.py on synthetic truth and ours images whose recall, precision, misses and spurious
shares are known exactly (numpy only)."""

import numpy as np
import pytest

from addon.core.compare import WINDOW, mirror_error

H, W = 40, 60
STEP = 0.01  # world units per pixel of the synthetic surface
FAR = np.array([100.0, 100.0, 100.0])  # a point the truth shows nowhere


def _plane():
    """Truth: a flat surface seen head-on, pixel (y, x) shows the point (x, y, 0) * STEP."""
    y, x = np.mgrid[0:H, 0:W].astype(float)
    return np.stack([x, y, np.zeros_like(x)], -1) * STEP


def _scene(object_columns=slice(None)):
    """The whole image is mirror; the truth shows the plane on ``object_columns``, sky elsewhere."""
    truth = _plane()
    mask = np.zeros((H, W), bool)
    mask[:, object_columns] = True
    truth[~mask] = np.nan
    return truth, mask, ~mask


def _error(truth, mask, sky, ours, shown):
    return mirror_error(truth, mask, ours, shown, sky=sky)


def test_ours_equal_to_the_truth():
    truth, mask, sky = _scene(slice(10, 50))
    e = _error(truth, mask, sky, np.nan_to_num(truth), mask.copy())
    assert e.recall() == 1.0 and e.precision() == 1.0
    assert e.misses() == 0.0 and e.spurious_share() == 0.0
    assert e.median() == 0.0


def test_ours_shifted_by_two_pixels():
    """Every point we show is shown by the truth two columns to the left: nothing is within 1 px,
    everything we show within 2; the first two columns show nothing of ours (missed)."""
    truth, mask, sky = _scene()
    ours = np.zeros_like(truth)
    ours[:, 2:] = truth[:, :-2]
    shown = np.zeros((H, W), bool)
    shown[:, 2:] = True
    e = _error(truth, mask, sky, ours, shown)
    assert e.recall(1) == 0.0 and e.precision(1) == 0.0
    assert e.recall(2) == pytest.approx((W - 2) / W) and e.precision(2) == 1.0
    assert e.misses() == pytest.approx(2 / W)
    assert np.all(e.pixels[:, 2:] == 2.0)


def test_extra_pixels_on_the_sky_lower_precision():
    """Ours is the truth on the object plus k sky pixels showing a point the truth never shows:
    precision drops to n / (n + k), recall stays 1, and those k pixels are spurious."""
    truth, mask, sky = _scene(slice(0, 30))
    ours = np.nan_to_num(truth)
    shown = mask.copy()
    extra = np.zeros((H, W), bool)
    extra[5:15, 40:52] = True  # 120 pixels, further than the window from the object
    ours[extra] = FAR
    shown |= extra
    e = _error(truth, mask, sky, ours, shown)
    n, k = mask.sum(), extra.sum()
    assert e.recall() == 1.0 and e.misses() == 0.0
    assert e.precision() == pytest.approx(n / (n + k))
    assert e.spurious_share() == pytest.approx(k / sky.sum())
    assert np.array_equal(e.spurious, extra)


def test_a_point_painted_one_pixel_onto_the_sky_is_precise_but_spurious():
    """At an object's silhouette, ours shows the edge point one pixel out, on the sky: the
    truth shows that point 1 px away (precise at 1 px), yet the pixel is spurious."""
    truth, mask, sky = _scene(slice(0, 30))
    ours = np.nan_to_num(truth)
    shown = mask.copy()
    ours[:, 30] = truth[:, 29]
    shown[:, 30] = True
    e = _error(truth, mask, sky, ours, shown)
    assert e.precision(1) == 1.0 and e.precision(0.5) == pytest.approx(1 - H / shown.sum())
    assert e.spurious_share() == pytest.approx(H / sky.sum())


def test_a_subset_is_precise_with_partial_recall():
    """Ours shows the truth exactly on a subset of the object pixels and nothing elsewhere."""
    truth, mask, sky = _scene(slice(5, 55))
    shown = np.zeros((H, W), bool)
    shown[:, 5:25] = True
    ours = np.where(shown[..., None], np.nan_to_num(truth), 0.0)
    e = _error(truth, mask, sky, ours, shown)
    assert e.precision() == 1.0
    assert e.recall() == pytest.approx(20 / 50) and e.misses() == pytest.approx(30 / 50)


def test_a_point_beyond_the_window_or_off_the_surface_is_a_miss():
    """The right point WINDOW + 2 px away is not searched (the window's edge, 2 footprints from
    it, is not accepted); a point 1.5 footprints off the surface is not accepted either;
    nothing shown gives NaN precision."""
    truth, mask, sky = _scene()
    ours = np.zeros_like(truth)
    d = WINDOW + 2
    ours[:, d:] = truth[:, :-d]
    shown = np.zeros((H, W), bool)
    shown[:, d:] = True
    assert _error(truth, mask, sky, ours, shown).recall(100) == 0.0
    lifted = np.nan_to_num(truth) + np.array([0.0, 0.0, 1.5 * STEP])
    e = _error(truth, mask, sky, lifted, np.ones((H, W), bool))
    assert e.misses() == 1.0 and e.precision(100) == 0.0
    assert np.isnan(_error(truth, mask, sky, ours, np.zeros((H, W), bool)).precision())
