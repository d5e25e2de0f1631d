import numpy as np
import pytest

from roverbed.estimation import heading_from_receivers, heading_from_velocity, min_trusted_speed
from roverbed.units import DEG


def _circular_std(a):
    return np.sqrt(-2 * np.log(np.abs(np.mean(np.exp(1j * a), axis=-1))))


def test_heading_from_velocity_closed_form_and_monte_carlo():
    rng = np.random.default_rng(1)
    cov = np.array([[4e-6, 1e-6], [1e-6, 1e-6]])
    v = np.array([[0.25, 0.0], [0.0, -0.25], [-0.2, 0.15]])
    h = heading_from_velocity(v, np.broadcast_to(cov, (3, 2, 2)))
    np.testing.assert_allclose(h.heading, np.arctan2(v[:, 1], v[:, 0]))
    # moving along +x only the y-velocity variance turns the heading: σ = σ_vy / |v|
    assert h.sigma[0] == pytest.approx(1e-3 / 0.25)
    assert h.sigma[1] == pytest.approx(2e-3 / 0.25)
    n = 20000
    samples = v[:, None, :] + rng.multivariate_normal([0, 0], cov, size=(3, n))
    mc = _circular_std(np.arctan2(samples[..., 1], samples[..., 0]) - h.heading[:, None])
    # sample std of n normals: relative standard error 1/sqrt(2n) ≈ 0.5 %; allow 4 of them plus 1 % linearisation
    np.testing.assert_allclose(mc, h.sigma, rtol=0.04)
    assert h.trusted.all()


def test_min_trusted_speed():
    cov = np.diag([4e-6, 1e-6])
    vmin = min_trusted_speed(cov, max_sigma=2 * DEG)
    assert vmin == pytest.approx(2e-3 / (2 * DEG))
    for direction in np.linspace(0, 2 * np.pi, 13):
        u = np.array([np.cos(direction), np.sin(direction)])
        above = heading_from_velocity(1.01 * vmin * u, cov, max_sigma=2 * DEG)
        assert above.trusted
    slow = heading_from_velocity(0.99 * vmin * np.array([0.0, 1.0]), cov, max_sigma=2 * DEG)
    assert not slow.trusted
    still = heading_from_velocity(np.zeros(2), cov)
    assert still.sigma == np.inf and not still.trusted


def test_heading_from_two_receivers():
    rng = np.random.default_rng(2)
    theta, b = 0.7, 0.4
    rear = np.array([1.0, 2.0])
    # receivers mounted along the rover's y axis: baseline angle π/2 in the body frame
    front = rear + b * np.array([np.cos(theta + np.pi / 2), np.sin(theta + np.pi / 2)])
    c = np.eye(2) * (0.5e-3) ** 2
    h = heading_from_receivers(rear, front, c, c, mount_angle=np.pi / 2)
    assert h.heading == pytest.approx(theta)
    assert h.sigma == pytest.approx(np.sqrt(2) * 0.5e-3 / b)
    n = 20000
    r1 = rear + rng.normal(size=(n, 2)) * 0.5e-3
    f1 = front + rng.normal(size=(n, 2)) * 0.5e-3
    hh = heading_from_receivers(r1, f1, np.broadcast_to(c, (n, 2, 2)), np.broadcast_to(c, (n, 2, 2)),
                                mount_angle=np.pi / 2)
    assert _circular_std(hh.heading - theta) == pytest.approx(float(h.sigma), rel=0.04)


def test_bad_shapes():
    with pytest.raises(ValueError, match="velocity"):
        heading_from_velocity(np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="max_sigma"):
        heading_from_velocity(np.ones(2), np.eye(2), max_sigma=0)
