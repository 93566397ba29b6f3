"""park_acceleration: the Park et al. 2008 field of a segment obstacle (contract)."""

import numpy as np
import pytest

from station.model import park_acceleration, park_potential
from station.model.geometry import closest_point_on_segment

A, B = np.array([-0.02, 0.05]), np.array([0.02, 0.05])


def _numeric_minus_grad(x, v, c, lam, beta, h=1e-7):
    g = np.zeros(2)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        g[i] = (park_potential(x + e, v, c, lam, beta) - park_potential(x - e, v, c, lam, beta)) / (2 * h)
    return -g


@pytest.mark.parametrize("seed", range(25))
def test_equals_minus_gradient_of_potential_with_closest_point_fixed(seed):
    rng = np.random.default_rng(seed)
    x = np.array([rng.uniform(-0.05, 0.05), rng.uniform(0.0, 0.04)])
    c = np.array(closest_point_on_segment(*x, *A, *B))
    r = x - c
    # a velocity that points towards the obstacle (cos < 0) at a random angle
    ang = np.arctan2(-r[1], -r[0]) + rng.uniform(-1.3, 1.3)
    v = rng.uniform(0.05, 1.0) * np.array([np.cos(ang), np.sin(ang)])
    lam, beta = rng.uniform(0.005, 0.05), rng.uniform(1.2, 6.0)
    phi = park_acceleration(x, v, A, B, lam, beta)
    expected = _numeric_minus_grad(x, v, c, lam, beta)
    assert np.linalg.norm(phi) > 0
    np.testing.assert_allclose(phi, expected, rtol=1e-5, atol=1e-9 * np.linalg.norm(expected))


@pytest.mark.parametrize("v", [[0.0, -0.3], [0.3, 0.0], [-0.2, 0.0], [0.2, -0.2]])
def test_zero_when_moving_away_or_perpendicular(v):
    x = np.array([0.0, 0.03])  # below the obstacle, r points down (-y)
    np.testing.assert_array_equal(park_acceleration(x, v, A, B, 0.02, 3.0), [0.0, 0.0])


@pytest.mark.parametrize("speed,p", [(0.2, 0.01), (0.5, 0.02), (1.0, 0.005)])
def test_head_on_is_lam_speed_over_p_squared_along_r(speed, p):
    lam, beta = 0.02, 3.0
    x = np.array([0.0, 0.05 - p])
    phi = park_acceleration(x, [0.0, speed], A, B, lam, beta)
    np.testing.assert_allclose(phi, [0.0, -lam * speed / p**2], rtol=1e-12, atol=1e-12)


def test_guarded_at_zero_speed_and_zero_distance():
    x_on = np.array([0.0, 0.05])
    assert np.all(park_acceleration([0.0, 0.04], [0.0, 0.0], A, B, 0.02, 3.0) == 0.0)
    assert np.all(park_acceleration([0.0, 0.04], [0.0, 1e-12], A, B, 0.02, 3.0) == 0.0)
    phi0 = park_acceleration(x_on, [0.0, 0.5], A, B, 0.02, 3.0)
    assert np.all(np.isfinite(phi0))
    for p in (1e-6, 1e-9, 1e-12):
        phi = park_acceleration([0.0, 0.05 - p], [0.0, 0.5], A, B, 0.02, 3.0)
        assert np.all(np.isfinite(phi)) and phi[1] < 0


def test_rejects_bad_shapes_and_beta():
    with pytest.raises(ValueError, match="x must have shape"):
        park_acceleration([0.0, 0.0, 0.0], [0, 1], A, B, 0.02, 2.0)
    with pytest.raises(ValueError, match="beta must be > 1"):
        park_acceleration([0.0, 0.0], [0, 1], A, B, 0.02, 1.0)
