"""The calibration residual as a random field in the voltage plane, and the sandwich covariance it gives.

A truncation residual is a function of the voltage (the focal-plane position) only: every beacon and yaw
that images at the same voltage sees the same calibration error.  It is modelled, per component c (x, y),
in the weighted units of the solve (rho_i = sqrt(w_i) e_i, ``projection``) as

    Cov(rho_ci, rho_cj) = nugget_c delta_ij + sqrt(w_i w_j) k_c(|v_i - v_j|),

white noise plus a stationary field k_c over the normalised voltages v (pairs across beacons and yaws
included).  k_c is fitted, by non-negative least squares, to the residual's empirical covariance binned by
voltage separation (pair estimate sum rho_i rho_j sqrt(w_i w_j) / sum w_i w_j, bins one median
nearest-neighbour distance wide) as a sum of 2-D kernels at length scales from that distance to
2 / (order + 1) (the spacing of an order-n Chebyshev truncation's oscillations):

    k(h) = sum_m  a_m exp(-q_m) + b_m (1 - q_m) exp(-q_m),   q_m = h^2 / (2 l_m^2),   a_m, b_m >= 0.

Both kernels are positive definite in the plane (spectra ~ exp(-l^2 kappa^2 / 2) and
~ kappa^2 exp(-l^2 kappa^2 / 2)); the second is band-pass, with the negative lobe a residual orthogonal to
the low orders has.  So K is positive definite by construction.  The white level is one for both
components, the mean of s_c^2 - k_c(0) (s_c^2: the residual's variance per degree of freedom; the PSD's
noise is the same on both outputs, and per component the difference is poorly determined), and each
component's kernel weights are scaled so that nugget + k_c(0) = s_c^2.

With the estimator's gain G (the information of the white-noise model, prior included, in prior-sigma
units) the error of the solved directions has covariance G (J^T K J / s^2 + I) G (``sandwich_middle`` gives
J^T K J); with K = s^2 I it is G, the white-noise covariance.  Pairs farther apart than four of the longest
length scales are taken as uncorrelated (the kernels are below e^-8 there); on a session of more than
PAIR_POINTS points the pairs of a fixed random PAIR_POINTS of them are summed (the fit's binned covariance
is a ratio, unchanged in expectation; J^T K J's pair sum rescaled by n(n-1) / (m(m-1)), unbiased).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from visnav_lab.calib.basis import n_coeffs

N_SCALES = 6
REACH = 4.0  # in units of the longest length scale
BLOCK_ENTRIES = 2_000_000  # pair distances held at once
PAIR_POINTS = 5000  # pairs are summed over at most this many points (a fixed random subset, sums rescaled)


@dataclass(frozen=True)
class ResidualField:
    """The fitted covariance of the residual: per component a nugget and a kernel sum (module docstring)."""

    scales: NDArray[np.float64]  # length scales l_m, normalised voltage units
    coef: NDArray[np.float64]  # (2, 2 * len(scales)): a_m, b_m interleaved, per component
    nugget: NDArray[np.float64]  # (2,): white variance per component (one level), weighted units
    total: NDArray[np.float64]  # (2,): s_c^2, the residual's variance per degree of freedom

    @property
    def reach(self) -> float:
        return REACH * float(self.scales[-1])

    @property
    def field_variance(self) -> NDArray[np.float64]:
        """k_c(0) per component."""
        return self.coef.sum(axis=1)

    def k(self, h: NDArray, c: int) -> NDArray[np.float64]:
        """k_c(h), the field's covariance at voltage separation h."""
        return _kernels(h, self.scales) @ self.coef[c]


def _kernels(h: NDArray, scales: NDArray) -> NDArray[np.float64]:
    """Columns exp(-q), (1 - q) exp(-q) for each length scale, q = h^2 / (2 l^2); shape h.shape + (2m,)."""
    q = np.asarray(h, float)[..., None] ** 2 / (2 * np.asarray(scales) ** 2)
    e = np.exp(-q)
    return np.stack([e, (1 - q) * e], axis=-1).reshape(q.shape[:-1] + (2 * len(scales),))


def _pair_subset(n: int) -> NDArray[np.int64]:
    """The points whose pairs are summed: all of them, or a fixed random PAIR_POINTS of a large session."""
    if n <= PAIR_POINTS:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).permutation(n)[:PAIR_POINTS])


def _blocks(u: NDArray, v: NDArray, reach: float) -> Iterator[tuple[slice, NDArray, NDArray]]:
    """(rows, distances to every point, in-reach mask without the point itself), a block of rows at a time."""
    n = len(u)
    step = max(16, BLOCK_ENTRIES // max(n, 1))
    for lo in range(0, n, step):
        rows = slice(lo, min(lo + step, n))
        d = np.hypot(u[rows, None] - u[None], v[rows, None] - v[None])
        near = d < reach
        near[np.arange(rows.stop - rows.start), np.arange(rows.start, rows.stop)] = False
        yield rows, d, near


def fit_residual_field(residual: NDArray, u: NDArray, v: NDArray, sqrt_w: NDArray, order: int) -> ResidualField:
    """Fit the field model to a projected residual (shape (n, 2), weighted units) at normalised voltages u, v."""
    rho = np.asarray(residual, float).reshape(len(u), 2)
    n = len(u)
    dof = max(n - n_coeffs(order), 1)
    total = np.sum(rho**2, axis=0) / dof
    spacing = float(np.median(cKDTree(np.column_stack([u, v])).query(np.column_stack([u, v]), k=2)[0][:, 1]))
    longest = 2.0 / (order + 1)
    spacing = max(min(spacing, longest), 1e-6)
    scales = np.geomspace(spacing, longest, N_SCALES) if longest > spacing else np.array([longest])
    reach = REACH * scales[-1]
    nb = int(np.ceil(reach / spacing))
    sub = _pair_subset(n)
    u, v, rho, sqrt_w = u[sub], v[sub], rho[sub], sqrt_w[sub]
    w = sqrt_w**2
    num = np.zeros((2, nb))
    den = np.zeros(nb)
    hsum = np.zeros(nb)
    for rows, d, near in _blocks(u, v, reach):
        idx = np.minimum((d[near] / spacing).astype(np.int64), nb - 1)
        ww = (w[rows, None] * w[None])[near]
        den += np.bincount(idx, ww, nb)
        hsum += np.bincount(idx, ww * d[near], nb)
        for c in range(2):
            pr = (rho[rows, c, None] * rho[None, :, c] * np.outer(sqrt_w[rows], sqrt_w))[near]
            num[c] += np.bincount(idx, pr, nb)
    ok = den > 0
    h = hsum[ok] / den[ok]
    a = _kernels(h, scales)
    bw = np.sqrt(den[ok] / den[ok].max())  # a bin's weight: its pair count, in units of the largest
    coef = np.zeros((2, a.shape[1]))
    for c in range(2):
        if ok.any():
            coef[c], _ = nnls(a * bw[:, None], num[c, ok] / den[ok] * bw)
    # one white level for both outputs (the PSD's noise is the same on x and y; per component it is the
    # difference of two close numbers, s_c^2 - k_c(0)), and each field takes the rest of its variance
    k0 = coef.sum(axis=1)
    white = float(np.clip(np.mean(total - np.minimum(k0, total)), 0.0, total.min()))
    nugget = np.where(k0 > 0, white, total)
    coef *= np.where(k0 > 0, (total - white) / np.where(k0 > 0, k0, 1.0), 0.0)[:, None]
    return ResidualField(scales, coef, nugget, total)


def sandwich_middle(field: ResidualField, j: NDArray, u: NDArray, v: NDArray, sqrt_w: NDArray) -> NDArray:
    """J^T K J for a Jacobian j of the flattened (x, y interleaved) residual, shape (2n, p): (p, p)."""
    n = len(u)
    p = j.shape[1]
    out = np.zeros((p, p))
    w = sqrt_w**2
    for c in range(2):
        jc = j[c::2]
        diag = field.nugget[c] + w * field.field_variance[c]
        out += (jc * diag[:, None]).T @ jc
    sub = _pair_subset(n)
    m = len(sub)
    pairs = np.zeros((p, p))
    js = [j[c::2][sub] for c in range(2)]
    for rows, d, near in _blocks(u[sub], v[sub], field.reach):
        kern = _kernels(d[near], field.scales) @ field.coef.T  # (pairs, 2)
        sw = np.outer(sqrt_w[sub][rows], sqrt_w[sub])[near]
        for c in range(2):
            kk = np.zeros(d.shape)
            kk[near] = kern[:, c] * sw
            pairs += js[c][rows].T @ (kk @ js[c])
    if m < n:  # the subset's pairs stand for all of them: each pair was kept with chance m(m-1) / (n(n-1))
        pairs *= n * (n - 1) / (m * (m - 1))
    out += pairs
    return 0.5 * (out + out.T)
