"""``visnav-lab replay``: a recorded session through the real sequencer into a new session, then a fit.

What the replayed session file is: a fresh format-v2 sweep session, written
by the same ``Sequencer`` and ``SweepFile`` as a live sweep, whose plan is
the source's recorded points in recording order (an aborted or killed source
replays only what it holds, so its replay is ``complete`` when every recorded
point was served).  Every point keeps the source's commanded and encoder
angles, mean voltages, light level, standard deviations, sample counts and
flags; ``t_start``, ``t_end`` and ``settle_s`` describe the replay itself.
The root attributes ``replay_of`` (absolute path), ``replay_of_sha256`` and
``replay_speed`` name the source, and the event log starts with a ``replay``
event.  With no ``out`` it goes to a new temporary directory
(``visnav-replay-*/NAME-replay.h5``); a replay never writes to its source.

``speed``: each point takes its recorded wall time (``t_end - t_start``)
divided by ``speed``; 0 = as fast as possible.  Sessions without timing (v1
imports) use the plan's estimate (move, settle, integration) instead.
"""

from __future__ import annotations

import shlex
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from visnav_lab.calib.fit import FitOptions, FitResult
from visnav_lab.errors import VisnavError
from visnav_lab.replay.devices import ReplayGimbal, ReplayPsd
from visnav_lab.replay.recording import Recording
from visnav_lab.session.sweep_file import SweepFile, check_space
from visnav_lab.signals import signal_name, stop_signals
from visnav_lab.sweep.sequencer import Outcome, Progress, Sequencer, identities

NO_WAIT_TIME_SCALE = 1e6
"""The sequencer's own waits (settling, retries) vanish: the replay gimbal sets the pace."""


@dataclass(frozen=True)
class ReplayOptions:
    speed: float = 0.0  # recorded time / wall time; 0 = as fast as possible
    fit: bool = False
    fit_out: Path | None = None  # default: NAME-fit beside the replayed session
    resume: bool = False  # continue an aborted replay in ``out``
    fit_options: FitOptions = field(default_factory=FitOptions)
    ignore_free_space: bool = False  # start even when the replayed session will not fit (warns)

    def fit_dir(self, out: str | Path) -> Path:
        """Where ``replay --fit`` writes the fit of the replayed session ``out``: ``fit_out``
        (``--fit-out``), else ``NAME-fit`` beside it (``out/a/s.h5`` -> ``out/a/s-fit``)."""
        if self.fit_out is not None:
            return Path(self.fit_out)
        out = Path(out)
        return out.with_name(f"{out.stem}-fit")


def replay_resume_command(source: str | Path, out: Path, speed: float, fit: FitOptions | None = None) -> str:
    """The command that continues an aborted replay (stored in the replayed session, printed on abort);
    ``fit``: the fit options of ``--fit`` (their ``--orders`` only when one was given)."""
    words = ["visnav-lab", "replay", str(source), "--out", str(out), "--resume", "--speed", f"{speed:g}"]
    if fit is not None:
        words.append("--fit")
        if fit.orders_arg is not None:
            words += ["--orders", f"{fit.orders_arg[0]}:{fit.orders_arg[1]}"]
    return shlex.join(words)


@dataclass
class ReplayResult:
    outcome: Outcome
    session_path: Path
    recording: Recording
    fit: FitResult | None = None
    fit_dir: Path | None = None


def default_out(source: Path) -> Path:
    return Path(tempfile.mkdtemp(prefix="visnav-replay-")) / f"{source.stem}-replay.h5"


def check_speed(speed: float) -> float:
    if not (isinstance(speed, (int, float)) and speed >= 0 and speed < float("inf")):
        raise VisnavError(f"--speed must be a number >= 0 (0 = as fast as possible), got {speed!r}")
    return float(speed)


def replay_session(
    source: str | Path,
    out: str | Path | None = None,
    opts: ReplayOptions = ReplayOptions(),
    *,
    on_progress: Callable[[Progress], None] | None = None,
    on_event: Callable[[str, str, int], None] | None = None,
    on_sequencer: Callable[[Sequencer], None] | None = None,
    on_recording: Callable[[Recording, Path], None] | None = None,
    handle_signals: bool = False,
) -> ReplayResult:
    """Replay ``source`` into ``out`` (see the module docstring); fit it when ``opts.fit``."""
    src = Path(source)
    speed = check_speed(opts.speed)
    rec = Recording.load(src)
    dst = Path(out) if out is not None else default_out(src)
    if dst.exists() and dst.resolve() == src.resolve():
        raise VisnavError(f"{dst}: is the session being replayed; choose another --out")
    if opts.resume and not dst.exists():
        raise VisnavError(f"{dst}: nothing to resume (no such replayed session)")
    bad = rec.plan.limit_problem()
    if bad:  # exactly as a sweep refuses its plan: before anything is written or moved
        raise VisnavError(f"{src}: the recorded points leave the rig's limits: {bad}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    check_space(dst, rec.plan, resume=opts.resume, override=opts.ignore_free_space, what="the replayed session")
    if on_recording:
        on_recording(rec, dst)
    gimbal = ReplayGimbal(rec, speed=speed)
    psd = ReplayPsd(gimbal)
    ids = identities(gimbal=gimbal, psd=psd)
    command = replay_resume_command(src, dst, speed, opts.fit_options if opts.fit else None)
    if opts.resume:
        sweep_file = SweepFile.resume(dst, rec.rig, rec.plan, ids, resume_command=command)
    else:
        sweep_file = SweepFile.create(dst, rec.rig, rec.plan, ids, resume_command=command,
                                      attrs={"replay_of": str(src.resolve()), "replay_of_sha256": rec.sha256,
                                             "replay_speed": speed})
    seq = Sequencer(rec.plan, gimbal, psd, sweep_file, time_scale=NO_WAIT_TIME_SCALE,
                    on_progress=on_progress, on_event=on_event,
                    change_yaw=gimbal.set_yaw)
    gimbal.interrupted = lambda: seq.aborting
    if opts.resume:
        rec.rewind(sweep_file.done_plan_indices())
    timing = "recorded timing" if rec.timed else "estimated timing (the file has none)"
    pace = f"speed {speed:g} x {timing}" if speed > 0 else "as fast as possible (speed 0)"
    note = (f"replay of {src.resolve()} ({rec.n_points} recorded points, "
            f"status {rec.session.attrs.get('status', '?')}), {pace}")
    sweep_file.log("replay", note)
    if on_event:
        on_event("replay", note, -1)
    if on_sequencer:
        on_sequencer(seq)
    try:
        with stop_signals(lambda signum: seq.abort(f"{signal_name(signum)} received"), enabled=handle_signals):
            outcome = seq.run()
    finally:
        sweep_file.close()
    result = ReplayResult(outcome, dst, rec)
    if opts.fit and outcome.disk_full is None:
        if outcome.recorded == 0:
            raise VisnavError(f"{dst}: the replay recorded no points; nothing to fit")
        from visnav_lab.report.page import command_line
        from visnav_lab.tasks.fit import fit_session

        try:
            result.fit, result.fit_dir = fit_session(dst, opts.fit_dir(dst), opts.fit_options, command=command_line(),
                                                     ignore_free_space=opts.ignore_free_space)
        except VisnavError as exc:
            raise VisnavError(f"{dst}: replayed ({outcome.recorded} points), but the fit failed: {exc}") from None
    return result
