"""``visnav-lab montecarlo``: N seeds of a scenario, simulated and estimated on all cores, settled statistics.

Each run r simulates the scenario with seed ``seed0 + r`` (:func:`visnav_lab.nav.simulate.simulate`: truth
from two inertial two-body orbits, never from an estimator's eq. 14), starts every estimator from the paper's
initial errors (:func:`visnav_lab.nav.initial.paper_initial_state`, same seed), and reduces its errors against
the truth (:func:`visnav_lab.tasks.navigate.errors_against_truth`) to settled statistics (epochs at least
``settle_s`` after the first). Over the runs: per estimator, quantity and axis the mean, standard deviation,
median, min and max of the runs' settled rms, the largest settled error, and the runs' speed (multiple of real
time). The MEKF also gets its NEES (12 states: attitude, rate, position, velocity) against its own covariance
(:func:`nees_summary`: per-epoch averages over the runs against their chi-square interval) and the rms of
error / sigma per axis.
The JSON is written atomically (temp file + rename). :func:`plot_fig7` draws the paper's Fig. 7 panels.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from visnav_lab import files
from visnav_lab.errors import VisnavError

PAPER_BOUNDS = {"attitude_deg": [0.3, 0.05, 0.05], "position_m": [0.01, 0.01, 0.01]}
"""The paper's Fig. 7 claims: roll (master x) within 0.3 deg, pitch and yaw within 0.05 deg, position 1 cm."""
FILTERS = ("observer", "mekf")
QUANTITIES = ("attitude_deg", "rate_radps", "position_m", "velocity_mps")


@dataclass(frozen=True)
class MonteCarloOptions:
    runs: int = 20
    estimators: tuple[str, ...] = FILTERS
    duration_s: float | None = None
    jobs: int | None = None
    settle_s: float = 600.0
    seed0: int = 1
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)  # per estimator, over the target's tables


def parse_estimators(text: str) -> tuple[str, ...]:
    """``observer,mekf`` -> ("observer", "mekf"); VisnavError naming an unknown one."""
    from visnav_lab.tasks.navigate import ESTIMATORS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise VisnavError("--estimator: give at least one of " + ", ".join(ESTIMATORS))
    for n in names:
        if n not in ESTIMATORS:
            raise VisnavError(f"--estimator {n!r}: unknown (valid: {', '.join(ESTIMATORS)})")
    return names


def mekf_sel12() -> np.ndarray:
    """The MEKF covariance's rows of [dphi, dw, dp, dv]: its state slices ATT, RATE, POS, VEL (ALPHA left out)."""
    from visnav_lab.nav import mekf

    return np.concatenate([np.arange(mekf.N_STATE)[s] for s in (mekf.ATT, mekf.RATE, mekf.POS, mekf.VEL)])


def _mekf_errors(result: Any, truth_idx: np.ndarray, truth: Any, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(errors (E,12), covariance (E,12,12)) of the MEKF's states [dphi, dw, dp, dv] at the epochs ``mask``
    (alpha marginalised): dphi with q_true = dq(dphi) (x) q_est (the filter's error), the others truth - estimate."""
    from visnav_lab.nav.rotations import quat_conj, quat_mul, quat_to_rotvec

    est = result.estimates
    k = truth_idx[mask]
    dphi = quat_to_rotvec(quat_mul(truth.q[k], quat_conj(est.q[mask])))
    err = np.concatenate([dphi, truth.w_radps[k] - est.w_radps[mask], truth.p_m[k] - est.p_m[mask],
                          truth.v_mps[k] - est.v_mps[mask]], axis=-1)
    sel = mekf_sel12()
    return err, result.P[mask][:, sel][:, :, sel]


def _z2(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Mean over the epochs of (error / sigma)^2 per axis of attitude, rate, position, velocity (12,)."""
    return np.mean(err**2 / np.diagonal(P, axis1=1, axis2=2), axis=0)


def nees_summary(per_epoch: np.ndarray, dof: int = 12) -> dict[str, Any]:
    """The NEES of R runs x E settled epochs against chi-square intervals that match each statistic.

    The runs are independent; a run's epochs are not (the error is a slow process: over 300 s of a settled run
    it keeps its sign), so a time average over E epochs is not a chi-square of R E dof. Reported: the
    per-epoch average over the runs, whose 95 % interval is chi2(dof R)/R, and the fraction of epochs inside
    it (about 0.95 for an honest covariance); its time average, against the same interval (a mean of
    correlated variables spreads no more than one of them: a conservative test); and, for reference only, the
    interval that would hold if all R E epochs were independent (too narrow here)."""
    from scipy.stats import chi2

    runs, epochs = per_epoch.shape
    avg = per_epoch.mean(axis=0)
    lo, hi = float(chi2.ppf(0.025, dof * runs) / runs), float(chi2.ppf(0.975, dof * runs) / runs)
    n = dof * runs * epochs
    return {"dof": dof, "runs": runs, "epochs": epochs, "time_average": float(avg.mean()),
            "per_epoch_interval_95": [lo, hi], "fraction_of_epochs_inside": float(np.mean((avg >= lo) & (avg <= hi))),
            "time_average_inside": bool(lo <= avg.mean() <= hi),
            "interval_if_all_epochs_independent": [float(chi2.ppf(0.025, n) / (runs * epochs)),
                                                   float(chi2.ppf(0.975, n) / (runs * epochs))],
            "note": "runs independent, epochs within a run correlated: the per-epoch interval applies (see doc)"}


def _settings(target: Any, name: str, opts: MonteCarloOptions) -> dict[str, Any]:
    """Estimator ``name``'s settings: the target's table, ``opts.settings`` over it."""
    return {**target.settings.get(name, {}), **opts.settings.get(name, {})}


def _start(name: str, truth: Any, seed: int) -> Any:
    """Estimator ``name``'s start: the paper's initial errors about the truth's first state (seed ``seed``); None
    for glsdc (single frame)."""
    from visnav_lab.nav.initial import paper_initial_state

    return None if name == "glsdc" else paper_initial_state(truth.state(0), seed)


def one_run(scenario_path: str, seed: int, opts: MonteCarloOptions) -> dict[str, Any]:
    """Simulate one seed and run every estimator on it: {estimator: settled statistics, speed, NEES}."""
    from visnav_lab.nav import mekf
    from visnav_lab.nav.bounds import nees
    from visnav_lab.nav.simulate import simulate
    from visnav_lab.tasks.navigate import (
        _truth_index,
        check_master_frame,
        error_statistics,
        errors_against_truth,
        load_estimator,
    )
    from visnav_lab.tasks.simulate import load_scenario

    scn, _ = load_scenario(scenario_path)
    sim = simulate(scn, duration_s=opts.duration_s, seed=seed)
    target, meas, truth = sim.target, sim.meas, sim.truth
    for name in opts.estimators:
        check_master_frame(name, meas, scenario_path)
    duration = float(meas.t_s[-1] - meas.t_s[0]) if len(meas.t_s) > 1 else 0.0
    out: dict[str, Any] = {"seed": seed, "duration_s": duration,
                           "master_frame": "LVLH" if meas.q_master is None else "not LVLH (q_master)"}
    for name in opts.estimators:
        settings, init = _settings(target, name, opts), _start(name, truth, seed)
        t0 = time.perf_counter()
        try:
            if name == "mekf":
                res = mekf.run(target, meas, init, settings)
                est = res.estimates
            else:
                est = load_estimator(name)(target, meas, init, settings)
        except ValueError as exc:
            raise VisnavError(f"{scenario_path}: {name}: {exc}") from None
        elapsed = time.perf_counter() - t0
        err = errors_against_truth(target, meas, est, truth)
        stats = error_statistics(err, opts.settle_s)["settled"]
        entry: dict[str, Any] = {"speed_x_realtime": duration / elapsed if elapsed > 0 else None,
                                 "n_not_ok": int(np.sum(est.status != "ok")), "settled": stats}
        if name == "mekf":
            idx = _truth_index(truth, np.asarray(meas.t_s, float))
            mask = (idx >= 0) & (meas.t_s >= meas.t_s[0] + opts.settle_s) & np.isfinite(est.q[:, 0])
            if mask.any():
                err12, P12 = _mekf_errors(res, idx, truth, mask)
                nees_k = nees(err12, P12)
                entry["nees_mean_12"] = float(np.mean(nees_k))
                entry["_nees_epochs"] = nees_k  # per settled epoch; aggregated, not kept per run
                entry["_z2"] = _z2(err12, P12)
        out[name] = entry
    return out


def _axis_summary(values: np.ndarray) -> dict[str, list[float]]:
    """Statistics over runs (rows) of per-axis numbers (columns)."""
    return {"mean": values.mean(0).tolist(), "std": values.std(0, ddof=1).tolist() if len(values) > 1 else
            [0.0] * values.shape[1], "median": np.median(values, 0).tolist(), "min": values.min(0).tolist(),
            "max": values.max(0).tolist()}


def aggregate(runs: Sequence[dict[str, Any]], opts: MonteCarloOptions) -> dict[str, Any]:
    """Settled statistics per estimator over the runs, with the paper's bounds beside them."""
    out: dict[str, Any] = {}
    for name in opts.estimators:
        entries = [r[name] for r in runs if name in r]
        block: dict[str, Any] = {"runs": len(entries)}
        for q in QUANTITIES:
            rms = [e["settled"][q]["rms"] for e in entries if e["settled"].get(q, {}).get("n", 0)]
            mx = [e["settled"][q]["max_abs"] for e in entries if e["settled"].get(q, {}).get("n", 0)]
            if not rms:
                block[q] = {"note": "not estimated"}
                continue
            block[q] = {"rms": _axis_summary(np.asarray(rms)), "max_abs_over_runs": np.max(mx, 0).tolist()}
            if q in PAPER_BOUNDS:
                bound = np.asarray(PAPER_BOUNDS[q])
                block[q]["paper_bound"] = bound.tolist()
                block[q]["max_within_paper_bound"] = (np.max(mx, 0) <= bound).tolist()
                block[q]["rms_within_paper_bound"] = (np.mean(rms, 0) <= bound).tolist()
        speeds = [e["speed_x_realtime"] for e in entries if e["speed_x_realtime"]]
        block["speed_x_realtime"] = {"median": float(np.median(speeds)), "min": float(np.min(speeds))} if speeds else None
        per_epoch = [e["_nees_epochs"] for e in entries if "_nees_epochs" in e]
        if per_epoch and len({len(x) for x in per_epoch}) == 1:
            block["nees"] = nees_summary(np.asarray(per_epoch))
            z2 = np.mean([e["_z2"] for e in entries], axis=0)
            block["error_over_sigma_rms"] = {q: np.sqrt(z2[3 * i:3 * i + 3]).tolist() for i, q in enumerate(
                ("attitude", "rate", "position", "velocity"))}
        out[name] = block
    return out


def posterior_bound_entry(scenario_path: str, opts: MonteCarloOptions, seed: int) -> dict[str, Any]:
    """The posterior Cramer-Rao bound along the scenario's truth (:func:`visnav_lab.nav.bounds.posterior_bound`:
    no process noise, zero information at the start, the image points seed ``seed``'s case has) at the settling
    time and at the end, and its rms over the settled epochs (comparable with the settled rms); per master axis
    in the QUANTITIES units. Only for the eq. 55 rate model (the bound's rate dynamics); else a note. Beside it:
    ``mekf_rate_model``, the bound with a free rate derivative (no eq. 55), and ``mekf_own_model``, the bound of
    the model the MEKF runs with the case's settings (:func:`_mekf_own_model`)."""
    from visnav_lab.nav.attitude import eq55_matrix
    from visnav_lab.nav.bounds import posterior_bound
    from visnav_lab.nav.simulate import simulate
    from visnav_lab.tasks.simulate import load_scenario

    scn, _ = load_scenario(scenario_path)
    if scn.attitude_model != "eq55":
        return {"note": f"not computed: attitude.model = {scn.attitude_model!r} (the bound models eq. 55 only)"}
    sim = simulate(scn, duration_s=opts.duration_s, seed=seed)
    t = np.asarray(sim.truth.t_s, float)
    kwargs: dict[str, Any] = {}
    if sim.meas.q_master is not None:  # a master frame that is not LVLH: the bound's eq. 14 in L
        kwargs["master"] = (sim.meas.q_master, sim.meas.w_master)
    t_settle = t[0] + opts.settle_s
    settled = t[t >= t_settle - 1e-9]
    t_eval = np.concatenate([[min(t_settle, t[-1]), t[-1]], settled])
    A = eq55_matrix(scn.inertia_s, scn.lam)
    mask = ~np.isnan(sim.meas.xy_m[..., 0])

    def at(rate_matrix: Any, free: bool, alpha_prior_sigma: Any = None) -> dict[str, Any]:
        b = posterior_bound(sim.target, sim.truth, t_eval, rate_matrix=rate_matrix, mask=mask,
                            free_rate_derivative=free, alpha_prior_sigma=alpha_prior_sigma, **kwargs)
        sig = {"attitude_deg": b["sig_att_deg"], "rate_radps": np.radians(b["sig_rate_degps"]),
               "position_m": b["sig_pos_m"], "velocity_mps": b["sig_vel_mps"]}
        d: dict[str, Any] = {"at_settle": {q: v[0].tolist() for q, v in sig.items()},
                             "at_end": {q: v[1].tolist() for q, v in sig.items()}}
        if len(settled):
            d["settled_rms"] = {q: np.sqrt(np.mean(v[2:] ** 2, axis=0)).tolist() for q, v in sig.items()}
        return d

    try:
        free = at(None, True)
        out: dict[str, Any] = {
            "note": "posterior Cramer-Rao bound (1 sigma) along the true trajectory: exact dynamics (eq. 55 rate "
                    "model with the true lambda and inertia), no process noise, no prior information; the data's "
                    "limit for any unbiased estimator",
            "t_settle_s": float(t_eval[0]), "t_end_s": float(t_eval[1]),
            "master_frame": "LVLH" if not kwargs else "not LVLH: linearised in LVLH, p and v turned to the master "
                                                     "frame (the measurements' master attitude)",
            **at(A, False),
            "mekf_rate_model": {"note": "the same with a free rate derivative instead of eq. 55 (dw/dt an unknown "
                                        "constant alpha, no noise): the bound of an estimator not told eq. 55 (the "
                                        "MEKF's rate_model = 'random_walk'; key name kept from session 2; the bound "
                                        "of the MEKF's own model is 'mekf_own_model')",
                                **free},
            "mekf_own_model": _mekf_own_model(sim, scn, opts, A, at, free)}
    except ValueError as exc:
        return {"note": f"not computed: {exc}"}
    return out


def _mekf_own_model(sim: Any, scn: Any, opts: MonteCarloOptions, A: np.ndarray,
                    at: Callable[..., dict[str, Any]], free: dict[str, Any]) -> dict[str, Any]:
    """The posterior bound of the model the MEKF runs here with its settings (the target's ``[mekf]`` table over
    ``opts.settings``; ``rate_model = "auto"`` resolved from the target's ``[attitude]``): for the random walk
    the free-rate-derivative bound (``free``); for eq55 the bound along the truth's eq. 55 with the mismatch of
    the MEKF's nominal inertia as an unknown constant alpha with the prior the MEKF gives it,
    sigma_alpha_i = inertia_rel_sigma lambda / I_nom,i x rms |w_i| over the truth (the MEKF's d w with d's initial
    sigma, :func:`visnav_lab.nav.mekf.initial_covariance`, the rate taken at its rms over the run: an
    approximation, alpha = d w varies with w). ``inertia_rel_sigma = 0``: the exact-model bound."""
    from visnav_lab.nav import mekf

    s = mekf.check_settings(_settings(sim.target, "mekf", opts), sim.target)
    base = {"rate_model": s["rate_model"], "why": s["rate_model_why"]}
    if s["rate_model"] != "eq55":
        return {**base, "note": "the MEKF runs the random walk: the free-rate-derivative bound (no eq. 55)", **free}
    rel = float(s["inertia_rel_sigma"])
    inertia = np.asarray(s["inertia_kgm2"], float).reshape(3)
    base.update(lam=float(s["rate_model_lambda"]), inertia_kgm2=inertia.tolist(), inertia_rel_sigma=rel)
    if rel == 0:
        return {**base, "note": "inertia_rel_sigma = 0: the MEKF is told its inertia exactly; the exact-model bound",
                **at(A, False)}
    w_rms = np.sqrt(np.mean(np.asarray(sim.truth.w_radps, float) ** 2, axis=0))
    sig_alpha = rel * mekf.rate_matrix(s) * w_rms
    b = at(A, True, alpha_prior_sigma=sig_alpha)
    return {**base, "alpha_prior_sigma_radps2": sig_alpha.tolist(),
            "note": f"eq. 55 with a nominal inertia known to {100 * rel:g} %: the mismatch as a constant alpha in "
                    "dw/dt with prior sigma inertia_rel_sigma lambda / I_nom x rms|w| (the MEKF's d w)", **b}

def run_montecarlo(scenario_path: str | Path, opts: MonteCarloOptions,
                   progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """N runs on ``opts.jobs`` processes (default: all cores); the aggregate and every run's numbers."""
    from visnav_lab.tasks.simulate import load_scenario

    path = str(scenario_path)
    load_scenario(path)  # bad files fail here, once, with file:line:key
    if opts.runs < 1:
        raise VisnavError(f"--runs {opts.runs}: must be >= 1")
    if opts.duration_s is not None and not opts.duration_s > 0:
        raise VisnavError(f"--duration {opts.duration_s}: must be > 0")
    jobs = max(1, min(opts.jobs or os.cpu_count() or 1, opts.runs))
    seeds = [opts.seed0 + r for r in range(opts.runs)]
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    if jobs == 1:
        for i, s in enumerate(seeds):
            results.append(one_run(path, s, opts))
            if progress:
                progress(i + 1, len(seeds))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(one_run, path, s, opts) for s in seeds]
            for i, fut in enumerate(as_completed(futures)):
                results.append(fut.result())
                if progress:
                    progress(i + 1, len(seeds))
    results.sort(key=lambda r: r["seed"])
    summary = aggregate(results, opts)
    for r in results:  # per-epoch arrays went into the summary; the per-run records keep numbers only
        for name in opts.estimators:
            for key in ("_nees_epochs", "_z2"):
                r.get(name, {}).pop(key, None)
    duration = results[0]["duration_s"]
    return {
        "scenario": path, "runs": opts.runs, "seeds": seeds, "jobs": jobs, "settle_s": opts.settle_s,
        "duration_s": duration, "estimators": list(opts.estimators),
        "windows": {"settled_s": [opts.settle_s, duration],
                    "note": "seconds from the first epoch: the settled statistics, the NEES and the posterior "
                            "bound's settled_rms are over every epoch in this window (4 Hz); 'all' is not used"},
        "master_frame": results[0].get("master_frame", "LVLH"),
        "initial_errors": "paper: 15 deg about each axis (signs by seed); rate 50 %, position 10 %, velocity 30 % "
                          "of each vector's norm along a random direction (by seed)",
        "axes": "master x (roll), y (pitch), z (yaw)", "wall_time_s": time.perf_counter() - t0,
        "summary": summary, "per_run": results,
        "posterior_bound": posterior_bound_entry(path, opts, seeds[0]),
    }


def write_json(doc: dict[str, Any], path: str | Path) -> Path:
    """Write ``doc`` to ``path`` all or nothing (temp file beside it, then rename)."""
    from visnav_lab.tasks.navigate import json_safe

    path = Path(path)
    if path.parent and not path.parent.exists():
        raise VisnavError(f"{path}: folder {path.parent} does not exist")
    return files.write_json(path, json_safe(doc))


def plot_fig7(truth: Any, estimates: dict[str, Any], path: str | Path, settle_s: float = 600.0,
              title: str = "") -> Path:
    """The paper's Fig. 7 for each estimator (a column each): attitude, rate, position and velocity errors
    per master axis against time, the MEKF's +-3 sigma dashed; y limits from the settled errors (the start's
    transient runs off the top, its size is in the legend). PNG written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visnav_lab.tasks.navigate import state_errors

    rows = [("attitude error (deg)", "att"), ("rate error (deg/s)", "w"), ("position error (m)", "p"),
            ("velocity error (m/s)", "v")]
    names = list(estimates)
    fig, axes = plt.subplots(4, len(names), figsize=(6.2 * len(names), 11), sharex=True, squeeze=False)
    colors = ("tab:red", "tab:green", "tab:blue")
    for c, name in enumerate(names):
        est = estimates[name]
        idx, e_all = state_errors(est, truth)
        ok = idx >= 0
        t = est.t_s[ok]
        errs = {"att": e_all["attitude_deg"], "w": np.degrees(e_all["rate_radps"]), "p": e_all["position_m"],
                "v": e_all["velocity_mps"]}
        sigs = {"att": est.sig_att_deg[ok], "w": np.degrees(est.sig_w_radps[ok]), "p": est.sig_p_m[ok],
                "v": est.sig_v_mps[ok]}
        settled = t >= t[0] + settle_s
        for r, (label, key) in enumerate(rows):
            ax = axes[r, c]
            e = errs[key]
            for j, axis in enumerate("xyz"):
                ax.plot(t, e[:, j], color=colors[j], lw=0.7, label=f"{axis} (first epoch {e[0, j]:+.3g})")
                s = sigs[key][:, j]
                if np.isfinite(s).any():
                    ax.plot(t, 3 * s, color=colors[j], lw=0.8, ls="--")
                    ax.plot(t, -3 * s, color=colors[j], lw=0.8, ls="--")
            ref = e[settled] if settled.any() else e
            lim = 4.0 * np.nanmax(np.abs(ref)) if np.isfinite(ref).any() else 1.0
            if np.isfinite(sigs[key][settled]).any():
                lim = max(lim, 4.0 * np.nanmax(sigs[key][settled]))
            ax.set_ylim(-lim, lim)
            ax.axvline(t[0] + settle_s, color="0.6", lw=0.8, ls=":")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
            if c == 0:
                ax.set_ylabel(label)
            if r == 0:
                ax.set_title(f"{name}" + (" (dashed: +-3 sigma)" if np.isfinite(sigs['att']).any() else ""))
        axes[-1, c].set_xlabel("t (s)  [dotted: settling time]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:
        with files.atomic_write(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def figure_run(scenario_path: str | Path, seed: int, opts: MonteCarloOptions, path: str | Path) -> dict[str, Any]:
    """Fig. 7 of one seed (the first run's) for the estimators; returns that run's settled statistics."""
    from visnav_lab.nav.simulate import simulate
    from visnav_lab.tasks.navigate import load_estimator
    from visnav_lab.tasks.simulate import load_scenario

    scn, _ = load_scenario(scenario_path)
    sim = simulate(scn, duration_s=opts.duration_s, seed=seed)
    ests = {}
    for name in opts.estimators:
        ests[name] = load_estimator(name)(sim.target, sim.meas, _start(name, sim.truth, seed),
                                          _settings(sim.target, name, opts))
    plot_fig7(sim.truth, ests, path, opts.settle_s,
              title=f"{Path(scenario_path).name}, seed {seed}: the paper's initial errors; settled after "
                    f"{opts.settle_s:g} s")
    return {"figure": str(path), "seed": seed}


def stderr_progress(label: str = "montecarlo") -> Callable[[int, int], None]:
    from visnav_lab.tasks.navigate import ProgressBar

    return ProgressBar(label, sys.stderr)
