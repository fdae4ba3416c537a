import numpy as np
import pytest

from runtime.belief import SensorModel, scaled
from runtime.observe import ObsSpec, observe, pad_map

S = SensorModel()


def one_vehicle(pos, others=(), heading=2, w=20, h=20, obstacles=None, spec=None):
    spec = spec or ObsSpec()
    rng = np.random.default_rng(0)
    t = rng.normal(scale=3.0, size=(h, w)).astype(np.float32)
    obst = np.zeros((h, w), dtype=bool) if obstacles is None else obstacles
    rel = np.array([[np.subtract(o, pos) for o in others]]).reshape(1, -1, 2)
    obs = observe(
        pad_map(t[None], spec.pad, 0.0),
        pad_map(np.ones((h, w), dtype=bool), spec.pad, False),
        pad_map(obst, spec.pad, True),
        np.array([pos]),
        np.array([heading]),
        rel,
        np.ones(rel.shape[:2], dtype=bool),
        spec,
        S,
        shape=(w, h),
    )[0]
    parts, i = {}, 0
    for name, n in spec.parts.items():
        parts[name] = obs[i : i + n]
        i += n
    return t, parts


def test_layout_sizes():
    spec = ObsSpec()
    assert spec.parts == {"w": 169, "c": 289, "o": 25, "d": 81, "heading": 8}
    assert spec.size == 572


def test_w_map_is_the_scaled_belief_around_the_vehicle_and_plus_one_outside():
    t, p = one_vehicle((2, 3))
    w = p["w"].reshape(13, 13)
    for dy in range(-6, 7):
        for dx in range(-6, 7):
            x, y = 2 + dx, 3 + dy
            want = scaled(t[y, x], S) if (0 <= x < 20 and 0 <= y < 20) else 1.0
            assert np.isclose(w[dy + 6, dx + 6], want)


def test_o_map_marks_obstacles_and_the_outside():
    obst = np.zeros((20, 20), dtype=bool)
    obst[4, 6] = True
    _, p = one_vehicle((5, 5), obstacles=obst)
    o = p["o"].reshape(5, 5)
    assert o[1, 3] == 1.0 and o.sum() == 1.0  # (6, 4) is dx=+1, dy=-1
    _, p = one_vehicle((0, 0))
    o = p["o"].reshape(5, 5)
    assert o[:2, :].all() and o[:, :2].all() and not o[2:, 2:].any()


def test_d_and_c_maps_show_neighbours():
    _, p = one_vehicle((10, 10), others=[(12, 9), (16, 10), (30, 30)])
    d = p["d"].reshape(9, 9)
    assert d[4 - 1, 4 + 2] == 1.0 and d.sum() == 1.0  # (16, 10) is 6 away: not within R_d
    c = p["c"].reshape(17, 17)
    assert c[8, 8 + 6] > c[8, 8 - 6]  # the Gaussian of the vehicle 6 cells east
    _, p = one_vehicle((10, 10), others=[(13, 5)])
    c = p["c"].reshape(17, 17)
    assert np.unravel_index(np.argmax(c), c.shape) == (8 - 5, 8 + 3)
    assert np.isclose(c.max(), 1.0)
    _, p = one_vehicle((10, 10), others=[(19, 10)])  # 9 away: not within R_c
    assert p["c"].sum() == 0.0


def test_heading_one_hot():
    _, p = one_vehicle((17, 2), heading=5)
    assert p["heading"].tolist() == [0, 0, 0, 0, 0, 1, 0, 0]


def test_obstacle_maps_shared_by_a_swarm_equal_one_map_per_vehicle():
    # two swarms of three, each swarm with its own obstacle map
    spec, rng, w, h = ObsSpec(), np.random.default_rng(4), 16, 16
    belief = pad_map(rng.normal(scale=3.0, size=(6, h, w)).astype(np.float32), spec.pad, 0.0)
    inside = pad_map(np.ones((h, w), dtype=bool), spec.pad, False)
    maps = pad_map(rng.random((2, h, w)) < 0.3, spec.pad, True)
    pos = rng.integers(0, 16, size=(6, 2))
    rel = np.zeros((6, 1, 2), dtype=np.int64)
    args = (pos, rng.integers(0, 8, size=6), rel, np.zeros((6, 1), dtype=bool), spec, S)
    shared = observe(belief, inside, maps, *args)
    per_vehicle = observe(belief, inside, np.repeat(maps, 3, axis=0), *args)
    assert np.array_equal(shared, per_vehicle)
    o = slice(spec.parts["w"] + spec.parts["c"], spec.parts["w"] + spec.parts["c"] + spec.parts["o"])
    assert not np.array_equal(shared[:3, o], observe(belief, inside, maps[1], *args)[:3, o])
    with pytest.raises(ValueError, match="evenly"):  # 6 vehicles over 4 maps
        observe(belief, inside, maps[:1].repeat(4, axis=0), *args)


def test_pad_map_equals_numpy_pad():
    rng = np.random.default_rng(2)
    for value, dtype in [(True, bool), (0.0, np.float32), (7, np.int64)]:
        a = (rng.random((2, 5, 7)) * 3).astype(dtype)
        for pad in (0, 1, 4):
            want = np.pad(a, [(0, 0), (pad, pad), (pad, pad)], constant_values=value)
            got = pad_map(a, pad, value)
            assert got.dtype == want.dtype and np.array_equal(got, want)


def test_c_map_of_whole_cell_offsets_equals_the_general_gaussians():
    # integer offsets take the cached patch table; float offsets of the same cells compute the
    # Gaussians directly: the maps must agree bit for bit
    spec, sensor = ObsSpec(), SensorModel()
    h = w = 30
    # pairs within R_c but none within R_d (the d-map indexes whole cells only)
    pos = np.array([[3, 3], [9, 3], [3, 10], [20, 20], [26, 21], [19, 27]])
    rel = pos[None, :, :] - pos[:, None, :]
    args = (
        pad_map(np.zeros((6, h, w), dtype=np.float32), spec.pad, 0.0),
        pad_map(np.ones((h, w), dtype=bool), spec.pad, False),
        pad_map(np.zeros((h, w), dtype=bool), spec.pad, True),
        pos,
        np.zeros(6, dtype=np.int64),
    )
    valid = ~np.eye(6, dtype=bool)
    whole = observe(*args, rel, valid, spec, sensor)
    general = observe(*args, rel.astype(np.float64), valid, spec, sensor)
    assert np.array_equal(whole, general)
    assert whole[:, spec.parts["w"] : spec.parts["w"] + spec.parts["c"]].any()
