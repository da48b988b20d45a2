"""Fisher information against a finite-difference information matrix, and the NOTES' single-frame bound."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from visnav_lab.nav import bounds
from visnav_lab.nav.measurement import jacobian
from visnav_lab.nav.rotations import from_scipy
from visnav_lab.nav.types import Sensor

PAPER_BEACONS = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
PAPER_P = np.array([94.0, 30.0, 30.0])


def boresight_along(p: np.ndarray) -> np.ndarray:
    """C_focal_to_master whose focal +Z (boresight) points along p (columns: focal axes in master)."""
    z = p / np.linalg.norm(p)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _points_scipy(rotvec_err: np.ndarray, q: np.ndarray, p: np.ndarray, X: np.ndarray, sensor: Sensor) -> np.ndarray:
    """Image points of attitude exp(-[e x]) C_s^m, written with scipy only (C_s^m = scipy matrix^T)."""
    C = Rotation.from_rotvec(rotvec_err).as_matrix().T @ Rotation.from_quat(q).as_matrix().T
    d = (sensor.C_focal_to_master.T @ (p[:, None] + C @ X.T)).T
    return -sensor.focal_length_m * d[:, :2] / d[:, 2:3]


def _fd_information(q, p, X, sensor, mask=None):
    H = np.zeros((len(X), 2, 6))
    for i in range(6):
        h = 1e-6 if i < 3 else 1e-6 * np.linalg.norm(p)
        e = np.zeros(6)
        e[i] = h
        plus = _points_scipy(e[:3], q, p + e[3:], X, sensor)
        minus = _points_scipy(-e[:3], q, p - e[3:], X, sensor)
        H[..., i] = (plus - minus) / (2 * h)
    if mask is not None:
        H = H[mask]
    Hf = H.reshape(-1, 6)
    return Hf.T @ Hf / sensor.sigma_m**2


def test_information_matches_finite_differences():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (6, 3))
    for k in range(20):
        p = rng.uniform(-1, 1, 3) * 0.3 + np.array([0, 0, rng.uniform(3, 60)])
        sensor = Sensor(0.01, 0.01 / 3000, 4.0, np.eye(3))
        q = from_scipy(Rotation.random(random_state=rng))
        mask = np.ones(6, bool)
        mask[k % 6] = False
        J = bounds.information(q, p, X, sensor, mask)
        Jfd = _fd_information(q, p, X, sensor, mask)
        s = np.sqrt(np.diag(Jfd))
        np.testing.assert_allclose(J / np.outer(s, s), Jfd / np.outer(s, s), atol=1e-6)
        # the bound is the inverse, and masking a beacon never adds information
        P = bounds.crb(q, p, X, sensor, mask)
        np.testing.assert_allclose(P @ J, np.eye(6), atol=1e-6)
        assert np.all(np.diag(P) >= np.diag(bounds.crb(q, p, X, sensor)) * (1 - 1e-9))


def test_paper_layout_reproduces_the_notes_bound():
    """NOTES-navigation.md: 1.52/1.95/1.95 deg, 231/75/75 cm, cond 4.1e4, for the paper's layout at [94,30,30] m.

    Our choice: boresight (focal +Z) along p, identity attitude (q = [0,0,0,1]); the bound does not depend on
    the roll of the focal frame about the boresight (isotropic focal-plane noise)."""
    sensor = Sensor(0.01, 0.01 / 3000, 4.0, boresight_along(PAPER_P))
    q = np.array([0.0, 0, 0, 1])
    P = bounds.crb(q, PAPER_P, PAPER_BEACONS, sensor)
    np.testing.assert_allclose(bounds.sigma_attitude_deg(P), [1.52, 1.95, 1.95], rtol=0.02)
    np.testing.assert_allclose(bounds.sigma_position_m(P) * 100, [231, 75, 75], rtol=0.02)
    assert 3.9e4 < np.linalg.cond(bounds.information(q, PAPER_P, PAPER_BEACONS, sensor)) < 4.3e4
    # rolling the focal frame about the boresight changes nothing
    roll = Rotation.from_rotvec([0, 0, 0.7]).as_matrix()
    P2 = bounds.crb(q, PAPER_P, PAPER_BEACONS, Sensor(0.01, 0.01 / 3000, 4.0, boresight_along(PAPER_P) @ roll))
    np.testing.assert_allclose(P2, P, rtol=1e-8, atol=1e-10 * np.abs(P).max())
    # 100x less noise: every sigma / 100
    P3 = bounds.crb(q, PAPER_P, PAPER_BEACONS, Sensor(0.01, 0.01 / 300000, 4.0, boresight_along(PAPER_P)))
    np.testing.assert_allclose(bounds.sigma_position_m(P3), bounds.sigma_position_m(P) / 100, rtol=1e-8)


def test_singular_geometry_gives_nan_not_numbers():
    sensor = Sensor(0.01, 0.01 / 3000, 4.0, boresight_along(PAPER_P))
    q = np.array([0.0, 0, 0, 1])
    two = np.array([True, True, False, False])
    assert np.all(np.isnan(bounds.crb(q, PAPER_P, PAPER_BEACONS, sensor, two)))
    # batched: one epoch singular, one fine
    P = bounds.crb(np.stack([q, q]), np.stack([PAPER_P, PAPER_P]), PAPER_BEACONS, sensor, np.stack([two, ~two | True]))
    assert np.all(np.isnan(P[0])) and np.all(np.isfinite(P[1]))


def test_mahalanobis_and_sigmas():
    J = np.diag([4.0, 1, 1, 1, 1, 100])
    P = bounds.invert_information(J)
    np.testing.assert_allclose(bounds.sigma_attitude_deg(P), np.degrees([0.5, 1, 1]))
    np.testing.assert_allclose(bounds.sigma_position_m(P), [1, 1, 0.1])
    assert bounds.mahalanobis2(np.array([0.5, 0, 0, 0, 0, 0.1]), J) == 2.0


def test_zero_epochs_give_empty_arrays_not_a_reshape_error():
    """navigate scores a truth that shares no epoch with the estimates through these (was a ValueError)."""
    sensor = Sensor(0.01, 0.01 / 3000, 4.0, np.eye(3))
    X = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    J = bounds.information(np.zeros((0, 4)), np.zeros((0, 3)), X, sensor, mask=np.zeros((0, 4), bool))
    assert J.shape == (0, 6, 6)
    P = bounds.crb(np.zeros((0, 4)), np.zeros((0, 3)), X, sensor)
    assert P.shape == (0, 6, 6) and bounds.sigma_attitude_deg(P).shape == (0, 3)


def test_information_with_each_points_own_sigma_is_the_weighted_sum():
    """Per-point sigmas: J = sum_j H_j^T H_j / sigma_j^2 over the points that count (plain loop here), a masked
    point's sigma ignored even when it is NaN; one sigma for all gives the scalar form's J."""
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (5, 3))
    sensor = Sensor(0.01, 0.01 / 3000, 4.0, np.eye(3))
    q = from_scipy(Rotation.random(3, random_state=rng))
    p = np.array([[0.1, -0.2, 8.0], [0.0, 0.3, 20.0], [-0.2, 0.1, 5.0]])
    H = jacobian(q, p, X, sensor)
    mask = np.ones((3, 5), bool)
    mask[1, 2] = mask[2, 0] = False
    sig = rng.uniform(1e-6, 5e-6, (3, 5))
    sig[1, 2] = np.nan
    J = bounds.information_from_jacobian(H, sig, mask)
    for k in range(3):
        ref = sum(H[k, j].T @ H[k, j] / sig[k, j] ** 2 for j in range(5) if mask[k, j])
        np.testing.assert_allclose(J[k], ref, rtol=1e-12)
    same = bounds.information_from_jacobian(H, np.full((3, 5), sensor.sigma_m), mask)
    np.testing.assert_allclose(same, bounds.information(q, p, X, sensor, mask), rtol=1e-12)
