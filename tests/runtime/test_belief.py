import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.belief import (
    SensorModel,
    declared,
    from_counts,
    increment,
    probability,
    resolved,
    scaled,
    uncertainty,
)


def bayes(p: float, z: bool, d: float, f: float) -> float:
    """Paper eq. 2, in probability space."""
    if z:
        return d * p / (d * p + f * (1 - p))
    return (1 - d) * p / ((1 - d) * p + (1 - f) * (1 - p))


@settings(max_examples=200, deadline=None)
@given(
    zs=st.lists(st.booleans(), min_size=0, max_size=40),
    d=st.floats(0.55, 0.98),
    f=st.floats(0.02, 0.5),
)
def test_log_odds_update_matches_eq2(zs, d, f):
    if not f < d:
        f, d = min(f, d) * 0.5, max(f, d)
    sensor = SensorModel(d=d, f=f)
    p, t = 0.5, np.float64(0.0)
    for z in zs:
        p = bayes(p, z, d, f)
        t = t + np.float64(sensor.q_hit if z else sensor.q_miss)
    assert probability(t) == pytest.approx(p, rel=1e-9, abs=1e-12)
    # the same belief from the two counts
    pos = sum(zs)
    assert float(from_counts(np.array(pos), np.array(len(zs) - pos), sensor)) == pytest.approx(
        float(t), abs=1e-4
    )


def test_increment_signs_and_values():
    s = SensorModel()
    inc = increment(np.array([True, False]), s)
    assert inc[0] == pytest.approx(np.log(0.3 / 0.9), rel=1e-6) and inc[0] < 0
    assert inc[1] == pytest.approx(np.log(0.7 / 0.1), rel=1e-6) and inc[1] > 0


def test_declared_resolved_and_uncertainty():
    s = SensorModel()
    thr = np.log(0.99 / 0.01)
    t = np.array([-thr - 0.01, -thr + 0.01, 0.0, thr - 0.01, thr + 0.01], dtype=np.float32)
    assert declared(t, s).tolist() == [True, False, False, False, False]
    assert resolved(t, s).tolist() == [True, False, False, False, True]
    assert probability(-thr - 0.01) >= 0.99
    eta = uncertainty(t, s)
    assert eta[2] == 1.0 and np.all(eta <= 1.0) and np.all(eta > 0)
    sc = scaled(np.array([-100.0, 0.0, 100.0]), s)
    assert sc.tolist() == [-1.0, 0.0, 1.0]


@pytest.mark.parametrize("kwargs", [{"d": 0.2, "f": 0.3}, {"p_bar": 0.4}, {"beta_eta": 0.0}, {"d": 1.0}])
def test_bad_sensor_model_is_refused(kwargs):
    with pytest.raises(ValueError):
        SensorModel(**kwargs)
