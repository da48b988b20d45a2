"""Entry points the CLI calls: build the state, the controller and the window, run Qt, screenshot.

``run_window`` owns the Qt event loop: it shows the window (or renders it
offscreen when only a screenshot is wanted), optionally starts the job at
once, and with ``screenshot`` saves the window after the job (and its fit)
has finished, then quits.  ``lifecycle.Lifecycle`` ends the program on
SIGINT / SIGTERM, on a destroyed window and on a lost display, aborting a
running job first (the session stays resumable); the caller then reports the
outcome (``visnav-lab gui`` exits 3 after an abort, as ``sweep`` does).
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path
from typing import Any, Callable

from visnav_lab.errors import VisnavError
from visnav_lab.gui.state import LiveState, fit_view
from visnav_lab.gui.worker import Callbacks, RunController


def qt_app(offscreen: bool = False) -> Any:
    """The QApplication (created once); offscreen when asked or when there is no display."""
    if offscreen:
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
        os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")  # "propagateSizeHints" noise
    elif not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("QT_QPA_PLATFORM")):
        raise VisnavError("no display for the live view (DISPLAY is not set); "
                          "use --screenshot PNG to render it offscreen")
    try:
        from pyqtgraph.Qt import QtWidgets
    except ImportError as exc:
        raise VisnavError(f"the live view needs the gui extra (pip install -e '.[gui]'): {exc}") from None
    app = QtWidgets.QApplication.instance()
    if app is None:
        app = QtWidgets.QApplication(["visnav-lab"])
        if app.platformName() == "":
            raise VisnavError("the live view could not open the display (no Qt platform plugin)")
    return app


def run_window(state: LiveState, controller: RunController, *, screenshot: str | Path | None = None,
               autostart: bool = True, on_finished: Callable[[Any], None] | None = None) -> RunController:
    """Show the live view until it is closed (or, with ``screenshot``, until the job is done);
    ``on_finished(window)`` runs when the job's end is drawn."""
    app = qt_app(offscreen=screenshot is not None)
    from visnav_lab.gui.lifecycle import FORCED_WAIT_S, Lifecycle
    from visnav_lab.gui.window import LiveWindow

    window = LiveWindow(state, controller)
    if screenshot is not None:
        def shoot() -> None:
            window.screenshot(screenshot)
            window.close()
            app.quit()

        window.finished.connect(shoot)
    if on_finished is not None:
        window.finished.connect(lambda: on_finished(window))
    life = Lifecycle(app, window, controller).install()
    try:
        window.show_fitted()
        if autostart:
            controller.start()
        elif screenshot is not None:
            window.finished.emit()  # nothing to run: render the window as it is
        app.exec()
        if controller.running:  # the loop ended some other way (display lost): stop the run cleanly
            controller.abort(life.ending or "the live view lost its display")
            controller.join(FORCED_WAIT_S if life.forced else 60.0)
    finally:
        life.restore()
    if controller.running:  # it would not stop: leave the file as a killed sweep would (resume copes with that)
        from visnav_lab.tasks.sweep import EXIT_ABORTED

        hint = f": {state.resume_hint}" if state.resume_hint else " with --resume"
        print(f"live view: the run did not stop in time after {life.ending or 'the window closed'}; exiting anyway "
              f"(continue the session{hint})", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_ABORTED)  # at once: no interpreter shutdown under a worker thread still inside HDF5
    if controller.error is not None and isinstance(controller.error, VisnavError):
        raise controller.error
    return controller


def preload(state: LiveState, session_path: Path) -> None:
    """``--resume``: what the session file already holds goes on screen before Start."""
    from visnav_lab.session import read_session

    if not session_path.exists():
        raise VisnavError(f"{session_path}: nothing to resume (no such session file)")
    session = read_session(session_path)
    # Said before the window opens (the sweep would refuse at Start): a map drawn from another plan's
    # grid indices would be wrong, and a complete session has nothing to resume.
    recorded = session.extras.get("plan", {}).get("attrs", {}).get("digest")
    if recorded is not None and recorded != state.plan.digest():
        raise VisnavError(f"{session_path}: the plan differs from the one recorded (digest {str(recorded)[:12]}...): "
                          "resume with the rig and --step it was recorded with")
    if session.attrs.get("status") == "complete":
        raise VisnavError(f"{session_path}: the sweep is already complete; nothing to resume")
    state.load_session(session)
    state.note(f"{session_path}: {state.done} of {state.total} points recorded, {state.to_go} to go; "
               "press Resume session")


def gui_resume_command(sweep_command: str, rig_path: str | None) -> str:
    """The ``visnav-lab gui`` form of a ``visnav-lab sweep ... --resume`` command."""
    words = shlex.split(sweep_command)
    words[1] = "gui"
    if rig_path is None and len(words) > 2 and words[2].startswith("<"):
        del words[2]  # gui defaults to the paper's rig
    return shlex.join(words)


def fit_command(out: Path, opts: Any) -> str:
    """The command that fits a replayed session later (after a cancelled fit)."""
    lo, hi = opts.fit_options.orders
    return shlex.join(["visnav-lab", "fit", str(out), "--out", str(opts.fit_dir(out)), "--orders", f"{lo}:{hi}"])


def replay_window_parts(session: str | Path, out: Path, opts: Any) -> tuple[LiveState, RunController]:
    """The state (preloaded from ``out`` on ``opts.resume``) and the controller of ``replay --gui``.

    The replay runs on the worker thread; the fit after it (``opts.fit``, only once the replay is
    complete) runs in a child process (``gui.fitchild``) so that Abort, a confirmed close or a
    signal cancels it: nothing of the fit is written, ``controller.cancelled == "fitting"``."""
    from dataclasses import replace

    from visnav_lab.gui.fitchild import FitCancelled, FitChild
    from visnav_lab.replay.recording import Recording
    from visnav_lab.replay.task import replay_session
    from visnav_lab.session import read_session

    rec = Recording.load(session)
    out = Path(out)
    state = LiveState(rec.plan, rec.rig.geometry, title=f"replay of {Path(session).name}", fit_expected=opts.fit)
    words = ["visnav-lab", "replay", str(session), "--out", str(out), "--resume", "--speed", f"{opts.speed:g}"]
    if opts.fit:
        lo, hi = opts.fit_options.orders
        words += ["--fit", "--orders", f"{lo}:{hi}"]
    state.resume_hint = shlex.join(words + ["--gui"])
    if opts.resume:
        preload(state, out)

    def job(resume: bool, cb: Callbacks) -> Any:
        result = replay_session(session, out, replace(opts, resume=opts.resume or resume, fit=False),
                                on_progress=cb.on_progress, on_event=cb.on_event, on_sequencer=cb.on_sequencer)
        o = result.outcome
        if not opts.fit or o.status != "complete" or o.disk_full is not None:
            return result
        if o.recorded == 0:
            raise VisnavError(f"{out}: the replay recorded no points; nothing to fit")
        lo, hi = opts.fit_options.orders
        fitter = FitChild(out, opts.fit_dir(out), opts.fit_options)
        cb.on_phase("fitting")
        cb.on_event("fit", f"fitting orders {lo}:{hi} to the replayed session (this takes a while; "
                           "Abort cancels it)", -1)
        cb.on_cancel(fitter.cancel)
        try:
            result.fit, result.fit_dir = fitter.run()
        except FitCancelled as exc:
            cb.on_event("fit", f"{exc}; fit later with: {fit_command(out, opts)}", -1)
        except VisnavError as exc:
            raise VisnavError(f"{out}: replayed ({o.recorded} points), but the fit failed: {exc}") from None
        finally:
            cb.on_cancel(None)
        return result

    def after(result: Any) -> list[tuple[str, Any]]:
        if result.fit is None:
            return []
        fit = result.fit
        grid = read_session(result.session_path).points["grid_index"]
        where = (f"order {fit.chosen_order} chosen ({fit.auto_rule}); results in {result.fit_dir} "
                 "(calibration.h5, report.html, coefficients.csv)")
        return [("fit", fit_view(fit, grid, rec.plan.grid_shape, str(result.fit_dir))),
                ("event", ("fit", where, -1))]

    return state, RunController(job, after, resuming=opts.resume)


def run_replay_window(session: str | Path, out: Path, opts: Any, *, screenshot: str | Path | None = None,
                      on_finished: Callable[[Any], None] | None = None) -> Any:
    """``visnav-lab replay --gui``: the replay (and fit) in the live view; returns the ReplayResult.

    A fit cancelled (Abort, a confirmed close, SIGINT/SIGTERM) ends the program with exit 3 after
    saying that the replayed session is complete and how to fit it later."""
    state, controller = replay_window_parts(session, out, opts)
    run_window(state, controller, screenshot=screenshot, on_finished=on_finished)
    result = controller.result
    if controller.cancelled == "fitting" and result is not None and result.fit is None:
        from visnav_lab.tasks.sweep import EXIT_ABORTED

        o = result.outcome
        print(f"replay complete: {o.recorded} of {o.total} points in {result.session_path}")
        print(f"fit cancelled: nothing of it was written; fit later with: {fit_command(Path(out), opts)}",
              file=sys.stderr)
        raise SystemExit(EXIT_ABORTED)
    return result


def sweep_window_parts(rig: Any, out: Path, opts: Any, *, resume_hint: str = "") -> tuple[LiveState, RunController]:
    """The state (preloaded from ``out`` on ``opts.resume``) and the controller of a sweep's live view."""
    from dataclasses import replace

    from visnav_lab.sweep.plan import build_plan
    from visnav_lab.tasks.sweep import run_sweep

    plan = build_plan(rig, step_deg=opts.step_deg)
    state = LiveState(plan, rig.geometry, title=f"sweep {Path(str(rig.source)).name} -> {out}")
    state.resume_hint = resume_hint
    if opts.resume:
        preload(state, Path(out))

    def job(resume: bool, cb: Callbacks) -> Any:
        return run_sweep(rig, out, replace(opts, resume=opts.resume or resume), on_progress=cb.on_progress,
                         on_event=cb.on_event, on_sequencer=cb.on_sequencer, handle_signals=False)

    return state, RunController(job, resuming=opts.resume)


def run_sweep_window(rig: Any, out: Path, opts: Any, *, screenshot: str | Path | None = None,
                     autostart: bool = True, resume_hint: str = "") -> Any:
    """``visnav-lab sweep --gui`` and ``visnav-lab gui``: a sweep in the live view; returns its Outcome."""
    state, controller = sweep_window_parts(rig, out, opts, resume_hint=resume_hint)
    run_window(state, controller, screenshot=screenshot, autostart=autostart)
    return controller.result
