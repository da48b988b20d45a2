"""Attitude kinematics (eq. 13) and rate models (eqs. 52-55), against independent code."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from visnav_lab.nav import attitude
from visnav_lab.nav.rotations import from_scipy, quat_to_dcm

I52 = np.diag([100.0, 120.0, 130.0])
I53 = np.diag([110.0, 115.0, 140.0])


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def test_propagate_quaternion_matches_dcm_ode():
    rng = np.random.default_rng(1)
    for _ in range(5):
        q0 = from_scipy(Rotation.random(random_state=rng))
        w = rng.normal(size=3) * 0.3
        dt = 2.7
        C0 = quat_to_dcm(q0)
        sol = solve_ivp(lambda _, c: (-_skew(w) @ c.reshape(3, 3)).ravel(), (0, dt), C0.ravel(),
                        method="DOP853", rtol=1e-12, atol=1e-13)
        q1 = attitude.propagate_quaternion(q0, w, dt)
        assert np.linalg.norm(q1) == pytest.approx(1.0, abs=1e-15)
        assert np.max(np.abs(quat_to_dcm(q1) - sol.y[:, -1].reshape(3, 3))) < 1e-10


def test_propagate_quaternion_matches_scipy_composition():
    rng = np.random.default_rng(2)
    q0 = from_scipy(Rotation.random(4, random_state=rng))  # batch
    w = rng.normal(size=(4, 3)) * 0.05
    dt = np.array([0.25, 1.0, 10.0, 0.0])
    q1 = attitude.propagate_quaternion(q0, w, dt)
    # C(t) = exp(-[w x] dt) C0; scipy's as_matrix of rotvec v is exp([v x])
    expect = Rotation.from_rotvec(-w * dt[:, None]).as_matrix() @ quat_to_dcm(q0)
    assert np.max(np.abs(quat_to_dcm(q1) - expect)) < 1e-14
    assert np.allclose(q1[3], q0[3])  # dt = 0 keeps q
    # zero rate is finite and the identity
    assert np.allclose(attitude.propagate_quaternion(q0[0], np.zeros(3), 5.0), q0[0])


def test_quaternion_rate_is_eq13():
    q = np.array([0.1, -0.2, 0.3, 0.0])
    q[3] = np.sqrt(1 - q[:3] @ q[:3])
    w = np.array([0.01, 0.02, -0.03])
    rho, q4 = q[:3], q[3]
    expect = 0.5 * np.concatenate([q4 * w + np.cross(rho, w), [-rho @ w]])
    assert np.allclose(attitude.quaternion_rate(q, w), expect, atol=1e-16)


def test_eq55_solution_and_integration():
    w0 = np.radians([0.065, 0.048, 0.03])
    t = np.linspace(0, 3600, 9)
    w = attitude.eq55_solution(w0, I52, 0.02, t)
    assert np.allclose(w, w0 * np.exp(0.02 * t[:, None] / np.diag(I52)), rtol=1e-13)
    # eq. 55 derivative
    assert np.allclose(attitude.eq55_rate(w[3], I52, 0.02), 0.02 * w[3] / np.diag(I52))
    q0 = from_scipy(Rotation.from_euler("xyz", [10, -20, 30], degrees=True))
    q, w_out = attitude.integrate_eq55(q0, w0, t, I52, 0.02)
    assert np.allclose(w_out, w)
    # independent: DCM ODE with the same analytic w(t)
    sol = solve_ivp(lambda tt, c: (-_skew(w0 * np.exp(0.02 * tt / np.diag(I52))) @ c.reshape(3, 3)).ravel(),
                    (0, t[-1]), quat_to_dcm(q0).ravel(), method="DOP853", t_eval=t, rtol=1e-12, atol=1e-13)
    C = sol.y.T.reshape(-1, 3, 3)
    assert np.max(np.abs(quat_to_dcm(q) - C)) < 1e-9
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("inertia", [I52, I53], ids=["eq52", "eq53"])
def test_euler_equations_conserve_momentum_and_energy(inertia):
    om0 = np.array([0.02, -0.01, 0.015])
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    t = np.linspace(0, 2000, 21)
    omega_m = lambda _: np.zeros(3)  # noqa: E731  master inertially fixed
    q, w, om_m, om_s = attitude.integrate_euler(q0, om0, t, inertia, omega_m)
    T = 0.5 * np.einsum("ki,ij,kj->k", om_s, inertia, om_s)
    assert np.allclose(T, T[0], rtol=1e-10)
    # angular momentum is constant in inertial (= master) axes: C_s^m I omega_s
    H = np.einsum("kij,kj->ki", quat_to_dcm(q), om_s @ inertia)
    assert np.allclose(H, H[0], atol=1e-10 * np.abs(H[0]).max())
    assert np.allclose(w, -np.einsum("kij,kj->ki", quat_to_dcm(q), om_s))


def test_euler_with_torque_and_free_master():
    # axisymmetric spin-up by a constant axial torque: omega_z = omega_z0 + tau t / I_z exactly
    I = np.diag([100.0, 100.0, 130.0])
    t = np.linspace(0, 100, 11)
    _, _, om_m, om_s = attitude.integrate_euler([0, 0, 0, 1], [0, 0, 0.01], t, I, inertia_m=I52,
                                                omega_m0=[0.0, 0.0, 0.0], torque_s=[0, 0, 0.13],
                                                torque_m=lambda tt: np.array([0.1, 0.0, 0.0]))
    assert np.allclose(om_s[:, 2], 0.01 + 0.13 * t / 130.0, rtol=1e-10)
    assert np.allclose(om_m[:, 0], 0.1 * t / 100.0, rtol=1e-10)  # master's own Euler equations
    with pytest.raises(ValueError):
        attitude.integrate_euler([0, 0, 0, 1], [0, 0, 0.01], t, I)


def test_relative_rate_kinematics():
    # finite-difference check that w = omega_m - C omega_s gives dC/dt = -[w x] C
    rng = np.random.default_rng(5)
    q0 = from_scipy(Rotation.random(random_state=rng))
    om_m, om_s = rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.01
    h = 1e-3
    # C_s^m = A_m A_s^T with A(t+h) = exp(-[omega h x]) A(t)
    Am, As = np.eye(3), quat_to_dcm(q0).T
    C = Am @ As.T
    Am2 = Rotation.from_rotvec(-om_m * h).as_matrix() @ Am
    As2 = Rotation.from_rotvec(-om_s * h).as_matrix() @ As
    dC = (Am2 @ As2.T - C) / h
    w = attitude.relative_rate(om_m, om_s, q0)
    assert np.allclose(dC, -_skew(w) @ C, atol=1e-5)


def _nasty_rate(tt):
    tt = np.asarray(tt, float)
    return np.stack([0.3 * np.sin(0.7 * tt), 0.2 * np.cos(1.3 * tt) + 0.1, 0.25 * np.sin(0.4 * tt + 1)], -1)


def test_magnus_propagation_against_an_integrator_and_its_order():
    """integrate_rate (exact 4th-order Magnus steps) against DOP853 of the DCM ODE on a fast, turning rate;
    halving the step divides the error by ~16 (a wrong commutator sign would leave 2nd order)."""
    q0 = from_scipy(Rotation.from_euler("xyz", [10, -20, 30], degrees=True))
    t = np.linspace(0, 50, 201)
    sol = solve_ivp(lambda tt, c: (-_skew(_nasty_rate(tt)) @ c.reshape(3, 3)).ravel(), (0, t[-1]),
                    quat_to_dcm(q0).ravel(), method="DOP853", t_eval=t, rtol=1e-13, atol=1e-14)
    C = sol.y.T.reshape(-1, 3, 3)
    errs = [np.max(np.abs(quat_to_dcm(attitude.integrate_rate(q0, _nasty_rate, t, h)) - C)) for h in (0.125, 0.0625)]
    assert errs[1] < 1e-8
    assert 12 < errs[0] / errs[1] < 20
    # requested times not on a uniform grid
    t2 = np.array([0.0, 0.01, 3.7, 3.71, 50.0])
    q2 = attitude.integrate_rate(q0, _nasty_rate, t2, 0.0625)
    sol2 = solve_ivp(lambda tt, c: (-_skew(_nasty_rate(tt)) @ c.reshape(3, 3)).ravel(), (0, 50.0),
                     quat_to_dcm(q0).ravel(), method="DOP853", t_eval=t2, rtol=1e-13, atol=1e-14)
    assert np.max(np.abs(quat_to_dcm(q2) - sol2.y.T.reshape(-1, 3, 3))) < 1e-8


def test_eq55_growth_bound():
    assert attitude.eq55_log_growth(I52, 0.02, 3600.0) == pytest.approx(0.02 / 100 * 3600)  # w_x doubles
    assert attitude.eq55_log_growth(I52, 0.0, 1e9) == 0.0
    w = attitude.eq55_solution(np.ones(3), I52, 0.02, [3600.0])[0]
    assert np.max(w) == pytest.approx(np.exp(attitude.eq55_log_growth(I52, 0.02, 3600.0)), rel=1e-12)


def test_target_rate_model_reads_the_attitude_table_and_refuses_a_bad_lambda():
    """The target's [attitude] table as the observer and the MEKF read it: (model, lambda), (None, None) for a
    target that says nothing, lambda only for eq55; a lambda that is not a finite number >= 0 is refused."""
    from visnav_lab.nav.attitude import target_rate_model
    from visnav_lab.nav.types import Sensor, Target

    sensor = Sensor(focal_length_m=0.01, sigma_m=1e-6, rate_hz=4.0, C_focal_to_master=np.eye(3))

    def tg(settings):
        return Target(sensor=sensor, orbit=None, beacon_ids=np.arange(4), beacons_m=np.eye(4, 3), settings=settings)

    assert target_rate_model(None) == (None, None)
    assert target_rate_model(tg({})) == (None, None)
    assert target_rate_model(tg({"attitude": {"lambda": 0.5}})) == (None, None)  # no model: says nothing
    assert target_rate_model(tg({"attitude": {"model": "euler"}})) == ("euler", None)
    assert target_rate_model(tg({"attitude": {"model": "eq55"}})) == ("eq55", None)
    got = target_rate_model(tg({"attitude": {"model": "eq55", "lambda": 3}}))
    assert got == ("eq55", 3.0) and isinstance(got[1], float)
    for bad in (-0.1, True, "0.02", float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"target \[attitude\] lambda must be a number >= 0"):
            target_rate_model(tg({"attitude": {"model": "eq55", "lambda": bad}}))
