"""Master frame vs LVLH: the transport theorem in frames.py against finite differences of a rotating frame;
the covariance turn against finite differences and samples of the state map."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav_lab.nav.frames import (
    lvlh_to_master,
    lvlh_to_master_covariance,
    lvlh_to_master_jacobian,
    master_at,
    master_attitude,
    master_to_lvlh,
    start_in_lvlh,
)
from visnav_lab.nav.rotations import dcm_to_quat, quat_to_dcm
from visnav_lab.nav.types import Measurements, State


def _rotating(t: np.ndarray, w: np.ndarray, c0: np.ndarray) -> np.ndarray:
    # dC/dt = -[w x] C with constant w (master components): C(t) = exp(-[w t x]) C0, built with scipy
    return np.stack([Rotation.from_rotvec(w * tk).as_matrix().T @ c0 for tk in t])


def test_velocity_in_a_rotating_master_frame_matches_finite_differences():
    rng = np.random.default_rng(3)
    w = np.array([0.002, -0.001, 0.0011])
    c0 = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t = np.linspace(0.0, 20.0, 2001)
    p_l = np.stack([94 + 0.3 * t, 30 * np.cos(0.01 * t), 30 + 0.02 * t**2], axis=1)
    v_l = np.stack([0.3 + 0 * t, -0.3 * np.sin(0.01 * t), 0.04 * t], axis=1)
    c = _rotating(t, w, c0)
    q = dcm_to_quat(c)
    ws = np.broadcast_to(w, (t.size, 3))
    p_m, v_m = lvlh_to_master(q, ws, p_l, v_l)
    np.testing.assert_allclose(p_m, np.einsum("kij,kj->ki", c, p_l), atol=1e-12)
    fd = np.gradient(p_m, t, axis=0)
    np.testing.assert_allclose(v_m[5:-5], fd[5:-5], atol=1e-6)
    back_p, back_v = master_to_lvlh(q, ws, p_m, v_m)
    np.testing.assert_allclose(back_p, p_l, atol=1e-10)
    np.testing.assert_allclose(back_v, v_l, atol=1e-12)


def test_master_attitude_defaults_to_lvlh_and_checks_shapes():
    meas = Measurements(t_s=np.arange(3.0), xy_m=np.zeros((3, 4, 2)))
    q, w = master_attitude(meas)
    np.testing.assert_array_equal(q, np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    np.testing.assert_array_equal(w, np.zeros((3, 3)))
    bad = Measurements(t_s=np.arange(3.0), xy_m=np.zeros((3, 4, 2)), q_master=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"\(3, 4\)"):
        master_attitude(bad)


def _random_pose(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    q = dcm_to_quat(Rotation.from_rotvec(rng.normal(size=(k, 3))).as_matrix().transpose(0, 2, 1))
    return q, rng.normal(scale=2e-3, size=(k, 3))


def test_covariance_jacobian_is_the_state_maps_finite_difference():
    """T of lvlh_to_master_jacobian against central differences of lvlh_to_master, column by column."""
    rng = np.random.default_rng(11)
    q, w = _random_pose(rng, 3)
    x0 = np.concatenate([rng.normal(scale=100.0, size=(3, 3)), rng.normal(scale=0.5, size=(3, 3))], axis=-1)
    T = lvlh_to_master_jacobian(q, w)
    assert T.shape == (3, 6, 6)
    h = 1e-3
    for j in range(6):
        dx = np.zeros(6)
        dx[j] = h
        hi = np.concatenate(lvlh_to_master(q, w, (x0 + dx)[:, :3], (x0 + dx)[:, 3:]), axis=-1)
        lo = np.concatenate(lvlh_to_master(q, w, (x0 - dx)[:, :3], (x0 - dx)[:, 3:]), axis=-1)
        np.testing.assert_allclose(T[:, :, j], (hi - lo) / (2 * h), atol=1e-10)


def test_covariance_turn_is_the_covariance_of_the_mapped_samples():
    """Samples of a 15-state [a (9), p^L, v^L] turned by lvlh_to_master: their sample covariance is
    lvlh_to_master_covariance of the samples' own covariance at at=9 (the map is linear: exact to rounding),
    the other states' block untouched; and, for the 6x6 block alone, near T P T^T of the true P."""
    rng = np.random.default_rng(5)
    q, w = _random_pose(rng, 1)
    A = rng.normal(size=(15, 15)) * np.r_[[1e-3] * 9, [0.5] * 3, [1e-3] * 3]
    P = A @ A.T
    x = rng.multivariate_normal(np.r_[np.zeros(9), 100.0, -20.0, 30.0, 0.1, 0.0, -0.2], P, size=20000)
    p_m, v_m = lvlh_to_master(q[0], w[0], x[:, 9:12], x[:, 12:15])
    y = np.concatenate([x[:, :9], p_m, v_m], axis=-1)
    S = np.cov(x, rowvar=False)
    got = lvlh_to_master_covariance(q[0], w[0], S, at=9)
    np.testing.assert_allclose(got, np.cov(y, rowvar=False), rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(got[:9, :9], S[:9, :9])
    # the 6x6 [p, v] block by itself (at=0), batched, against the true covariance: sampling error only
    P6 = lvlh_to_master_covariance(np.stack([q[0]] * 2), np.stack([w[0]] * 2), np.stack([P[9:, 9:]] * 2))
    np.testing.assert_array_equal(P6[1], P6[0])
    sd = np.sqrt(np.diag(P6[0]))
    np.testing.assert_allclose(np.sqrt(np.diag(np.cov(y[:, 9:], rowvar=False))), sd, rtol=0.03)
    # a master frame equal to LVLH leaves the covariance as it is
    ident = lvlh_to_master_covariance([0.0, 0.0, 0.0, 1.0], np.zeros(3), P, at=9)
    np.testing.assert_array_equal(ident, P)
    with pytest.raises(ValueError, match="n >= 15"):
        lvlh_to_master_covariance(q[0], w[0], P[:12, :12], at=9)


def test_start_between_epochs_is_turned_with_the_master_attitude_then():
    """master_at between two epochs: the earlier one's attitude carried over the offset at its rate, against
    scipy's rotating frame; start_in_lvlh undoes lvlh_to_master at that attitude, and is the identity for m = L."""
    rng = np.random.default_rng(8)
    w = np.array([0.001, 0.002, -0.0015])
    c0 = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t = np.arange(0.0, 3.0, 0.25)
    c = _rotating(t, w, c0)
    meas = Measurements(t_s=t, xy_m=np.zeros((len(t), 4, 2)), q_master=dcm_to_quat(c),
                        w_master=np.broadcast_to(w, (len(t), 3)).copy())
    q, wk = master_at(meas, 1.1)  # nearest epoch 1.0 s, carried 0.1 s
    np.testing.assert_allclose(quat_to_dcm(q), _rotating(np.array([1.1]), w, c0)[0], atol=1e-12)
    np.testing.assert_array_equal(wk, w)
    p_l, v_l = np.array([94.0, 30.0, 30.0]), np.array([0.01, -0.2, 0.03])
    p_m, v_m = lvlh_to_master(q, wk, p_l, v_l)
    got = start_in_lvlh(meas, State(t_s=1.1, q=np.array([0.0, 0, 0, 1]), p_m=p_m, v_mps=v_m, w_radps=np.zeros(3)))
    np.testing.assert_allclose(got[0], p_l, atol=1e-12)
    np.testing.assert_allclose(got[1], v_l, atol=1e-14)
    plain = Measurements(t_s=t, xy_m=np.zeros((len(t), 4, 2)))
    same = start_in_lvlh(plain, State(t_s=1.1, q=np.array([0.0, 0, 0, 1]), p_m=p_m, v_mps=v_m, w_radps=np.zeros(3)))
    np.testing.assert_array_equal(same[0], p_m)
    np.testing.assert_array_equal(same[1], v_m)
