"""``visnav-lab simulate``: a scenario file in, a navigation case folder out, all or nothing.

Reads and checks the scenario (one VisnavError naming file, line and key), simulates it
(:mod:`visnav_lab.nav.simulate`), and writes target.toml, meas.csv, truth.csv, scenario.toml (a copy of
the input) and with ``psd`` meas_psd.csv through :func:`visnav_lab.case.write_case`, which builds the
folder beside the destination and renames it into place only when everything is written.
"""

from __future__ import annotations

import math
import re
import shutil
import sys
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from visnav_lab.case import write_case
from visnav_lab.case.target import psd_record
from visnav_lab.errors import VisnavError
from visnav_lab.files import ensure_free_space, nearest_existing, read_text
from visnav_lab.nav.scenario import Scenario, parse_scenario
from visnav_lab.nav.simulate import Progress, Simulation, simulate


@dataclass(frozen=True)
class SimulateResult:
    out_dir: Path
    scenario: Scenario
    sim: Simulation


_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-]+)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")


def locate(text: str, dotted: str) -> int | None:
    """Line (1-based) of a dotted key such as ``sensor.sigma_m`` or ``beacons[2].position_m``; the table's
    header line if the key is not written; None if neither is found."""
    parts = dotted.split(".")
    m = re.fullmatch(r"([A-Za-z0-9_\-]+)\[(\d+)\]", parts[0])
    index = int(m.group(2)) if m else 0
    parts[0] = m.group(1) if m else parts[0]
    parts = [re.sub(r"\[\d+\]$", "", p) for p in parts]
    key = parts[-1]
    section = ".".join(parts[:-1])
    counts: dict[str, int] = {}
    current, current_index = "", 0
    header_line = None
    for n, line in enumerate(text.splitlines(), start=1):
        h = _HEADER.match(line)
        if h:
            current = h.group(2)
            current_index = counts.get(current, -1) + 1 if h.group(1) == "[[" else 0
            if h.group(1) == "[[":
                counts[current] = current_index
            if current in (section, dotted) and current_index == index and header_line is None:
                header_line = n
            continue
        k = _KEY.match(line)
        if k and k.group(1) == key and current == section and current_index == index:
            return n
        if k and not section and current == "" and k.group(1) == key:
            return n
    return header_line


def load_scenario(path: str | Path) -> tuple[Scenario, str]:
    """Read and check a scenario file: (scenario, its text); VisnavError naming file:line and key."""
    path = Path(path)
    text = read_text(path, "scenario file")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VisnavError(f"{path}: not valid TOML: {exc}") from None
    try:
        return parse_scenario(doc), text
    except ValueError as exc:
        msg = str(exc)
        key = msg.split(":", 1)[0]
        line = locate(text, key)
        raise VisnavError(f"{path}:{line}: {msg}" if line else f"{path}: {msg}") from None


CASE_FILES = ("target.toml", "meas.csv", "truth.csv", "meas_psd.csv", "scenario.toml")
"""What simulate writes: an --out holding only these may be replaced, anything else is refused."""


def check_out(out_dir: str | Path) -> None:
    """Refuse an --out that is not a folder, or that holds anything simulate did not write (a navigate
    result, the user's notes): replacing the folder would delete it."""
    out = Path(out_dir)
    try:
        for parent in reversed(out.parents):
            if parent.exists() and not parent.is_dir():
                raise VisnavError(f"--out {out_dir}: {parent} is a file, not a folder; choose another --out")
        if not out.exists():
            return
        if not out.is_dir():
            raise VisnavError(f"--out {out_dir}: exists and is not a folder; choose another --out")
        foreign = sorted(p.name for p in out.iterdir() if p.name not in CASE_FILES or not p.is_file())
    except OSError as exc:
        raise VisnavError(f"--out {out_dir}: cannot be read: {exc.strerror or exc}") from None
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        raise VisnavError(f"--out {out_dir}: holds files simulate did not write ({shown}); replacing the case "
                          "would delete them: choose another --out or move them")


def _scenario_error(path: Path, text: str, exc: ValueError, duration_given: bool) -> VisnavError:
    msg = str(exc)
    key = msg.split(":", 1)[0]
    if duration_given and key == "run.duration_s":
        return VisnavError(f"--duration: {msg.split(':', 1)[1].strip()}")
    line = locate(text, key)
    if duration_given and key == "attitude.lambda":
        msg += " (with --duration)"
    return VisnavError(f"{path}:{line}: {msg}" if line else f"{path}: {msg}")


def simulate_case(scenario_path: str | Path, out_dir: str | Path, *, duration_s: float | None = None,
                  seed: int | None = None, psd: bool = False, progress: Progress | None = None,
                  warn: Callable[[str], None] | None = None,
                  ignore_free_space: bool = False) -> SimulateResult:
    """``visnav-lab simulate``: scenario file -> case folder ``out_dir``.  ``warn`` gets one line per
    warning (default: stderr)."""
    scn, text = load_scenario(scenario_path)
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise VisnavError(f"--duration: must be a finite number of seconds > 0, got {duration_s!r}")
    if seed is not None and seed < 0:
        raise VisnavError(f"--seed: must be >= 0, got {seed!r}")
    check_out(out_dir)
    try:
        sim = simulate(scn, duration_s=duration_s, seed=seed, psd=psd, progress=progress)
    except ValueError as exc:
        raise _scenario_error(Path(scenario_path), text, exc, duration_s is not None) from None
    say = warn or (lambda line: print(line, file=sys.stderr))
    for w in sim.warnings:
        say(f"simulate: warning: {w}")
    check_out(out_dir)  # again: something may have been written there while simulating
    k, n = sim.meas.xy_m.shape[:2]
    # CSV text: ~50 bytes per meas row, ~250 per truth row, ~70 per PSD row
    needed = k * n * (50 + (70 if sim.psd is not None else 0)) + k * 250
    if shutil.disk_usage(nearest_existing(out_dir)).total > 0:  # not on a pseudo-filesystem (/proc)
        ensure_free_space(out_dir, needed, "the simulated case", override=ignore_free_space, warn=say)
    try:
        target = sim.target
        if sim.psd is not None:  # which sensor model made the voltages ([psd] of target.toml)
            target = replace(target, settings={**target.settings, "psd": psd_record(sim.sensor_model)})
        out = write_case(out_dir, target, sim.meas, sim.truth, psd=sim.psd, scenario_text=text)
    except OSError as exc:
        raise VisnavError(f"--out {out_dir}: cannot write the case there: {exc.strerror or exc}") from None
    return SimulateResult(out_dir=out, scenario=scn, sim=sim)


def summary(result: SimulateResult) -> str:
    """Three lines for the terminal: what was written, what the geometry was, the master frame and view."""
    sim = result.sim
    k, n = sim.meas.xy_m.shape[:2]
    import numpy as np

    rng = np.linalg.norm(sim.truth.p_m, axis=1)
    lines = [f"simulate: {k} epochs x {n} beacons ({sim.meas.t_s[-1]:g} s at {result.scenario.sensor.rate_hz:g} Hz)"
             f" -> {result.out_dir}",
             f"simulate: range {rng.min():.1f}..{rng.max():.1f} m; "
             f"{sim.n_missing} beacon-epochs not seen; {int((sim.meas.n_visible < 4).sum())} epochs with < 4 beacons",
             f"simulate: master frame {result.scenario.master_attitude}; beacons in view {int(sim.meas.n_visible.min())}"
             f"..{int(sim.meas.n_visible.max())}; largest off-axis angle {sim.max_off_axis_deg:.3g} deg"
             + (f" (the secondary's centre: {sim.max_centre_off_deg:.2g} deg)"
                if result.scenario.master_attitude == "track" else "")]
    return "\n".join(lines)


def main_progress(stream=None) -> Progress:
    """A progress bar on ``stream`` (default: the current sys.stderr)."""
    from visnav_lab.tasks.navigate import ProgressBar

    return ProgressBar("simulate", stream=stream if stream is not None else sys.stderr)
