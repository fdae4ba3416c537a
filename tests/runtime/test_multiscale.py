"""The multi-scale view against a cell-by-cell reading of its definition."""

import numpy as np
import pytest

from runtime.belief import SensorModel, uncertainty
from runtime.multiscale import NEIGHBOURS, PLANES, SIDES, SIZE, WINDOW, multiscale, neighbours, pyramid

SENSOR = SensorModel()


def brute_pyramid(t, pos):
    """Each block's cells, one by one."""
    v, h, w = t.shape
    eta = uncertainty(t, SENSOR)
    suspect = (t < 0) & (t > -SENSOR.threshold)
    out = np.zeros((v, len(SIDES), PLANES, WINDOW, WINDOW))
    half = WINDOW // 2
    for r in range(v):
        x, y = pos[r]
        for lv, s in enumerate(SIDES):
            for i in range(WINDOW):
                for j in range(WINDOW):
                    ys = [y + (i - half) * s - s // 2 + d for d in range(s)]
                    xs = [x + (j - half) * s - s // 2 + d for d in range(s)]
                    cells = [(yy, xx) for yy in ys for xx in xs if 0 <= yy < h and 0 <= xx < w]
                    out[r, lv, 0, i, j] = sum(eta[r, yy, xx] for yy, xx in cells) / s**2
                    out[r, lv, 1, i, j] = len(cells) / s**2
                    out[r, lv, 2, i, j] = 1 - 0.5 ** sum(bool(suspect[r, yy, xx]) for yy, xx in cells)
    return out.reshape(v, -1)


@pytest.mark.parametrize("shape", [(30, 20), (16, 16)])
def test_pyramid_is_its_definition(shape):
    rng = np.random.default_rng(3)
    w, h = shape
    t = (rng.normal(size=(4, h, w)) * 3).astype(np.float32)
    pos = np.array([[0, 0], [w - 1, h - 1], [w // 2, 3], [5, h // 2]])
    got = pyramid(t, pos, SENSOR)
    np.testing.assert_allclose(got, brute_pyramid(t, pos), rtol=1e-6, atol=1e-6)
    assert got.shape == (4, len(SIDES) * PLANES * WINDOW**2)


def test_the_view_points_at_unsearched_water():
    # the west half searched (resolved empty), the east half not: from the middle, the blocks
    # east carry the uncertainty, the blocks west almost none
    t = np.zeros((1, 60, 60), dtype=np.float32)
    t[:, :, :30] = 2 * SENSOR.threshold
    got = pyramid(t, np.array([[30, 30]]), SENSOR).reshape(len(SIDES), PLANES, WINDOW, WINDOW)
    eta9, inside9 = got[1, 0], got[1, 1]  # 9-cell blocks: 81 x 81 cells around (30, 30)
    full = inside9 == 1.0
    east, west = np.zeros_like(full), np.zeros_like(full)
    east[:, WINDOW // 2 + 1 :], west[:, : WINDOW // 2] = True, True
    assert full[east].any() and full[west].any()
    assert eta9[full & east].min() > 0.99 and eta9[full & west].max() < 1e-3
    assert eta9[inside9 == 0].max() < 1e-9  # outside the area: nothing to learn


def test_neighbours_are_listed_nearest_first_and_padded():
    rel = np.array([[[0, 0], [3, 4], [1, 0], [8, 8]]])
    near = np.array([[False, True, True, False]])
    got = neighbours(rel, near, 9.0).reshape(NEIGHBOURS, 3)
    np.testing.assert_allclose(got[0], [1 / 9, 0, 1])
    np.testing.assert_allclose(got[1], [3 / 9, 4 / 9, 1])
    assert not got[2:].any()


def test_multiscale_size_and_progress():
    t = np.zeros((2, 20, 20), dtype=np.float32)
    rel = np.zeros((2, 2, 2), dtype=np.int64)
    out = multiscale(
        t, np.array([[1, 1], [5, 5]]), rel, np.zeros((2, 2), bool), np.array([0.0, 0.5]), 9, SENSOR
    )
    assert out.shape == (2, SIZE) and out.dtype == np.float32
    np.testing.assert_array_equal(out[:, -1], [0.0, 0.5])
