"""K-fold cross-validation of every order and roughness weight, with the selection inside the folds.

The folds are drawn over the *candidate* points (in front of the lens, finite,
not flagged saturated: facts of each point alone).  Everything that is a
statistic of many points is decided on the training fold only (issue 12,
item 6): the light threshold (Otsu's split of the training sums, or
``--min-sum``), the gross-outlier rejection (``selection.reject_outliers`` on
the training points), the weights (``--weights light``: the light model and
its local scale fitted to the fold's lit training points; ``FoldSelection.weights``)
and the training fold's own fit.  A held-out point is
scored when the training fold's rules would have used it: its sum above the
training threshold, its residual to the training fold's outlier fit below the
training fold's outlier threshold.  One data factorisation per fold serves
every order and every roughness weight (``lsq.data_factor`` then
``lsq.regularise``).

The result holds per fold, order and weight the held-out sum of squares, so
the CV RMS, its standard error over the folds (the one-standard-error rule)
and the choice of weight per order all come from one pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from visnav_lab.calib.basis import n_coeffs
from visnav_lab.calib.lsq import data_factor, regularise

Say = Callable[[str], None]


@dataclass
class FoldSelection:
    """What one training fold's own rules decided (indices into the candidate pool)."""

    train: NDArray[np.int64]  # training points kept by the fold's own selection
    test: NDArray[np.int64]  # held-out points the fold's rules would have used (scored)
    not_scored: dict[str, int] = field(default_factory=dict)  # held-out points its rules drop, by reason
    weights: NDArray[np.float64] | None = None  # the fold's own weights at ``train`` (None: unweighted)


@dataclass
class CrossValidation:
    """Held-out squared residuals: ``sq[w, o, k, axis]`` for weight w, order o, fold k."""

    orders: list[int]
    roughness: list[float]
    sq: NDArray[np.float64]
    counts: NDArray[np.float64]  # scored held-out points per fold
    not_scored: dict[str, int]

    def rms(self) -> NDArray[np.float64]:
        """CV RMS per weight, order and axis: shape (weights, orders, 2)."""
        return np.sqrt(self.sq.sum(axis=2) / self.counts.sum())

    def combined(self) -> NDArray[np.float64]:
        """Combined CV RMS sqrt((x^2 + y^2) / 2) per weight and order."""
        return np.sqrt(self.sq.sum(axis=(2, 3)) / (2 * self.counts.sum()))

    def standard_error(self) -> NDArray[np.float64]:
        """Standard error over the folds of the combined CV RMS, per weight and order: the standard
        deviation of the folds' mean squared errors / sqrt(K), carried to RMS units (d sqrt = d / 2 sqrt)."""
        k = len(self.counts)
        fold_mse = self.sq.sum(axis=3) / (2 * self.counts)  # (weights, orders, folds)
        se_mse = np.std(fold_mse, axis=2, ddof=1) / math.sqrt(k) if k > 1 else np.full(fold_mse.shape[:2], np.nan)
        return se_mse / (2 * np.maximum(self.combined(), np.finfo(float).tiny))

    def best_weight(self) -> NDArray[np.int64]:
        """Per order, the index of the roughness weight with the smallest combined CV RMS."""
        return np.argmin(np.nan_to_num(self.combined(), nan=np.inf), axis=0)


def one_standard_error(orders: list[int], cv: NDArray[np.float64], se: NDArray[np.float64]) -> tuple[int, str]:
    """The lowest order whose CV RMS is within one standard error (over folds) of the minimum's."""
    cv = np.nan_to_num(np.asarray(cv, float), nan=np.inf)
    best = int(np.argmin(cv))
    se_best = float(se[best]) if np.isfinite(se[best]) else 0.0
    limit = cv[best] + se_best
    chosen = orders[int(np.flatnonzero(cv <= limit)[0])]
    rule = (f"one standard error: the lowest order whose combined CV RMS is within one standard error over "
            f"the folds ({se_best * 1e6:.3g} um) of the minimum ({cv[best] * 1e6:.3g} um at order "
            f"{orders[best]})")
    return chosen, rule


def cross_validate(
    design: NDArray[np.float64],
    targets: NDArray[np.float64],
    folds: list[FoldSelection],
    *,
    orders: list[int],
    roughness: list[float],
    ridge_rel: float,
    say: Say = lambda _msg: None,
) -> CrossValidation:
    """Score every order and roughness weight on the held-out points of every fold.

    ``design`` and ``targets`` have one row per candidate point the folds mention (the indices of
    ``FoldSelection``); each fold's own weights (``FoldSelection.weights``) are normalised to mean 1."""
    top = orders[-1]
    sq = np.zeros((len(roughness), len(orders), len(folds), 2))
    counts = np.zeros(len(folds))
    not_scored: dict[str, int] = {}
    for k, fold in enumerate(folds):
        say(f"cross-validation fold {k + 1}/{len(folds)}")
        wk = None if fold.weights is None else fold.weights / fold.weights.mean()
        base = data_factor(design, targets, wk, order=top, rows=fold.train)
        h_test, g_test = design[fold.test], targets[fold.test]
        counts[k] = len(fold.test)
        for reason, n in fold.not_scored.items():
            not_scored[reason] = not_scored.get(reason, 0) + n
        for w_idx, mu in enumerate(roughness):
            f = regularise(base, ridge_rel=ridge_rel, roughness=mu, cond=False)
            for o_idx, order in enumerate(orders):
                r = g_test - h_test[:, : n_coeffs(order)] @ f.coefficients(order)
                sq[w_idx, o_idx, k] = np.sum(r**2, axis=0)
    return CrossValidation(orders, list(roughness), sq, counts, not_scored)
