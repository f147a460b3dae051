import numpy as np
import pytest

from vitlctl.core import so3
from vitlctl.core.metrics import attitude_error_stats_deg, error_stats, vector_error_stats


def test_known_answers():
    s = error_stats(np.array([0.1, 0.1, 0.1, 0.1]))
    assert np.isclose(s["mse"], 0.01) and np.isclose(s["rmse"], 0.1) and np.isclose(s["mae"], 0.1)
    s = error_stats(np.array([0.0, 2.0]))
    assert np.isclose(s["mse"], 2.0) and np.isclose(s["rmse"], np.sqrt(2)) and np.isclose(s["mae"], 1.0)


def test_vector_errors_use_the_norm():
    a = np.zeros((10, 3))
    b = np.tile([3.0, 4.0, 0.0], (10, 1))
    s = vector_error_stats(a, b)
    assert np.isclose(s["mae"], 5.0) and np.isclose(s["mse"], 25.0)


def test_attitude_error_degrees():
    ra = np.stack([np.eye(3)] * 5)
    rb = np.stack([so3.exp(np.array([0.0, np.deg2rad(10.0), 0.0]))] * 5)
    s = attitude_error_stats_deg(ra, rb)
    assert np.isclose(s["mae"], 10.0) and np.isclose(s["mse"], 100.0)
    # symmetric in its arguments
    assert np.isclose(attitude_error_stats_deg(rb, ra)["mae"], 10.0)


def test_empty_is_an_error():
    with pytest.raises(ValueError, match="at least one sample"):
        error_stats(np.array([]))
