"""The hybrid's cross-validation builds each fold's design matrices once (order k's columns are a
prefix of the highest order's, eq. 6): the same CV curve and order as refitting every order from
its own design matrix."""

from __future__ import annotations

import numpy as np
import pytest

from visnav_lab.calib.basis import Normalisation, design_matrix, n_coeffs
from visnav_lab.compare.lens_correction import LensCorrectionMethod
from visnav_lab.compare.samples import Samples
from visnav_lab.compare.split import prepare_samples
from visnav_lab.synthetic import grid_points, simulate_points


def _per_order_curve(method: LensCorrectionMethod, train: Samples) -> dict[int, float]:
    """The CV curve computed the plain way: every order's design matrices built afresh."""
    n = len(train)
    fold = np.random.default_rng(method.seed).permutation(n) % method.folds
    n_fit = n - int(np.ceil(n / method.folds))
    orders = [k for k in range(method.max_order + 1) if 3 * n_coeffs(k) <= n_fit]
    sq = dict.fromkeys(orders, 0.0)
    for j in range(method.folds):
        fit, val = train.subset(fold != j), train.subset(fold == j)
        lens = method._lens(fit)
        norm = Normalisation.from_data(fit.vx, fit.vy)
        fx, fy = lens.xy(fit.vx, fit.vy)
        vx, vy = lens.xy(val.vx, val.vy)
        sw = np.sqrt(fit.weight)
        for k in orders:
            h = design_matrix(*norm.apply(fit.vx, fit.vy), k)
            c, *_ = np.linalg.lstsq(h * sw[:, None], np.column_stack([fit.gx - fx, fit.gy - fy]) * sw[:, None],
                                    rcond=None)
            d = design_matrix(*norm.apply(val.vx, val.vy), k) @ c
            sq[k] += float(np.sum((val.gx - vx - d[:, 0]) ** 2 + (val.gy - vy - d[:, 1]) ** 2))
    return {k: float(np.sqrt(sq[k] / (2 * n))) for k in orders}


def test_order_k_columns_are_a_prefix_of_the_highest_orders():
    u, v = np.random.default_rng(0).uniform(-1, 1, (2, 50))
    top = design_matrix(u, v, 8)
    for k in range(9):
        assert np.array_equal(design_matrix(u, v, k), top[:, : n_coeffs(k)])


@pytest.mark.parametrize("family", ["opencv_fisheye", "opencv_plumb_bob"])
def test_cv_curve_matches_refitting_every_order_from_its_own_design_matrix(paper_rig, family):
    r, p = grid_points((-50, 50, 5), (-50, 50, 5))
    samples, _ = prepare_samples(simulate_points(paper_rig.geometry, r, p, seed=4), paper_rig.geometry)
    w = np.random.default_rng(1).uniform(0.3, 3.0, len(samples))  # unequal weights: the sqrt-weighting counts
    train = Samples(samples.vx, samples.vy, samples.gx, samples.gy, w / w.mean(), samples.focal_length_m,
                    samples.bias_m)
    method = LensCorrectionMethod(family, max_order=6)
    order, curve = method._choose(train)
    want = _per_order_curve(method, train)
    assert set(curve) == set(want) == set(range(7))
    for k in want:
        assert abs(curve[k] - want[k]) <= 1e-12 * want[k], (k, curve[k], want[k])
    assert order == min(want, key=want.get)
