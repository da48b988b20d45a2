"""The live view, offscreen: a real Qt window over the real sequencer replaying a recorded session."""

from __future__ import annotations

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyqtgraph")
from pyqtgraph.Qt import QtCore, QtGui, QtWidgets  # noqa: E402

from tests.test_replay import SMALL_ORDERS, aborted, recorded  # noqa: F401 (the session fixtures)
from visnav_lab.gui.app import qt_app
from visnav_lab.gui.state import LiveState, fit_view
from visnav_lab.gui.window import LiveWindow
from visnav_lab.gui.worker import RunController
from visnav_lab.replay import Recording, ReplayOptions, replay_session
from visnav_lab.session import read_session


@pytest.fixture(scope="module")
def app():
    return qt_app(offscreen=True)


def make_window(source: Path, out: Path, opts: ReplayOptions = ReplayOptions()) -> LiveWindow:
    rec = Recording.load(source)
    state = LiveState(rec.plan, rec.rig.geometry, title="test", fit_expected=opts.fit)
    state.resume_hint = f"visnav-lab replay {source} --out {out} --resume --gui"

    def job(resume, cb):
        from dataclasses import replace

        def on_event(kind, message, index):
            cb.on_event(kind, message, index)
            if kind == "complete" and opts.fit:
                cb.on_phase("fitting")

        return replay_session(source, out, replace(opts, resume=resume), on_progress=cb.on_progress,
                              on_event=on_event, on_sequencer=cb.on_sequencer)

    def after(result):
        if result.fit is None:
            return []
        grid = read_session(result.session_path).points["grid_index"]
        return [("fit", fit_view(result.fit, grid, rec.plan.grid_shape))]

    window = LiveWindow(state, RunController(job, after), poll_ms=20)
    window.show_fitted()
    return window


def wait_for(app, condition, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise AssertionError("timed out waiting for the live view")
        app.processEvents()
        time.sleep(0.005)
    app.processEvents()


def png_pixels(path: Path) -> np.ndarray:
    import pyqtgraph as pg
    from pyqtgraph.Qt import QtGui

    image = QtGui.QImage(str(path))
    assert not image.isNull(), path
    rgb = image.convertToFormat(QtGui.QImage.Format.Format_RGB32)  # kept alive: the array views its buffer
    return pg.functions.ndarray_from_qimage(rgb)[..., :3].copy()


def colour_count(pixels: np.ndarray) -> int:
    """Distinct RGB colours in an (h, w, 3) uint8 image (each packed into one integer: the same count
    as ``np.unique(rows, axis=0)``, 20x faster on a screenshot)."""
    px = pixels.reshape(-1, 3).astype(np.uint32)
    return int(np.unique(px[:, 0] << 16 | px[:, 1] << 8 | px[:, 2]).size)


def heat_map_region(window: LiveWindow, pixels: np.ndarray) -> np.ndarray:
    top_left = window.map_plot.mapTo(window, window.map_plot.rect().topLeft())
    w, h = window.map_plot.width(), window.map_plot.height()
    return pixels[top_left.y():top_left.y() + h, top_left.x():top_left.x() + w]


def test_window_opens_idle_with_start_enabled(app, recorded, tmp_path):
    window = make_window(recorded, tmp_path / "r.h5")
    app.processEvents()
    assert window.isVisible() and "live view" in window.windowTitle()
    assert window.start_button.isEnabled()
    assert not window.pause_button.isEnabled() and not window.abort_button.isEnabled()
    assert window.state.filled == 0 and not (tmp_path / "r.h5").exists()
    window.close()


def test_replayed_session_fills_the_heat_map(app, recorded, tmp_path):
    window = make_window(recorded, tmp_path / "r.h5")
    window.start_button.click()
    finished = []
    window.finished.connect(lambda: finished.append(True))
    wait_for(app, lambda: finished)
    n_roll, n_pitch = window.state.plan.grid_shape
    assert window.state.filled == n_roll * n_pitch == 81
    shown = window.image.image
    assert shown.shape == (9, 9) and np.isfinite(shown).all()
    src = read_session(recorded).points
    grid = src["grid_index"].astype(int)
    last = {g: s for g, s in zip(grid, src["sum"]) if g >= 0}
    np.testing.assert_array_equal(shown.ravel()[list(last)], list(last.values()))
    assert window.progress.value() == window.progress.maximum() == 87
    assert window.controller.status == "complete" and not window.start_button.isEnabled()
    assert "complete" in window.log.toPlainText()
    window.close()


def test_pause_resume_and_abort_buttons(app, recorded, tmp_path):
    out = tmp_path / "r.h5"
    window = make_window(recorded, out, ReplayOptions(speed=0.5))
    c = window.controller
    window.start_button.click()
    wait_for(app, lambda: window.state.done >= 3)
    window.pause_button.click()
    wait_for(app, lambda: c.status == "paused")
    window.poll()  # draw what was recorded before the pause took effect
    held = window.state.done
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:
        app.processEvents()
    window.poll()
    assert window.state.done == held and c.sequencer.state == "paused"
    assert window.resume_button.isEnabled() and not window.pause_button.isEnabled()
    window.resume_button.click()
    wait_for(app, lambda: window.state.done >= held + 2)
    window.abort_button.click()
    wait_for(app, lambda: not c.running)
    window.poll()
    assert c.outcome.status == "aborted" and c.outcome.reason == "abort button"
    assert c.sequencer.gimbal.stop_calls == 1
    assert read_session(out).attrs["status"] == "aborted"
    kinds = list(read_session(out).extras["events"]["kind"])
    assert kinds.count(b"pause") == 1 and kinds.count(b"resume") == 1 and kinds[-1] == b"abort"
    assert window.start_button.isEnabled() and window.start_button.text() == "Resume session"
    window.start_button.click()
    wait_for(app, lambda: c.outcome is not None and c.outcome.status == "complete", timeout=60)
    assert read_session(out).n_points == 87
    window.close()


def test_screenshot_is_not_blank_and_changes_as_points_arrive(app, recorded, tmp_path):
    window = make_window(recorded, tmp_path / "r.h5", ReplayOptions(speed=1.0))
    before = png_pixels(window.screenshot(tmp_path / "before.png"))
    window.start_button.click()
    wait_for(app, lambda: window.state.filled >= 20)
    during = png_pixels(window.screenshot(tmp_path / "during.png"))
    filled = window.state.filled
    wait_for(app, lambda: window.state.filled >= filled + 10)
    after = png_pixels(window.screenshot(tmp_path / "after.png"))
    window.abort_button.click()
    wait_for(app, lambda: not window.controller.running)
    for px in (before, during, after):
        assert px.shape[0] > 500 and colour_count(px) > 50  # not blank
    a, b, c = (heat_map_region(window, px) for px in (before, during, after))
    assert np.abs(a.astype(int) - b).sum() > 0 and np.abs(b.astype(int) - c).sum() > 0
    window.close()


def test_fit_shows_the_residual_map_and_order_curve(app, recorded, tmp_path):
    window = make_window(recorded, tmp_path / "r.h5", ReplayOptions(fit=True, fit_options=SMALL_ORDERS))
    app.processEvents()
    # before the fit: residual cannot be chosen, and the order panel says it comes after the fit
    assert not window.mode_box.model().item(1).isEnabled() and "after a fit" in window.mode_box.itemText(1)
    assert window.order_note.isVisible() and "after the fit" in window.order_note.text()
    assert not window.order_plot.isVisible()
    window.start_button.click()
    wait_for(app, lambda: window.state.fit is not None and not window.controller.running, timeout=60)
    wait_for(app, lambda: window.redraws > 0 and window.mode_box.currentData() == "residual")
    fit = window.state.fit
    assert list(fit.orders) == [1, 2, 3, 4, 5]
    assert window.controller.phase == "fitting"  # the status said so between the sweep and the fit's end
    assert np.isfinite(window.image.image).sum() >= 50
    assert np.nanmax(window.image.image) < 1000  # µm, the residual, not the light level
    assert "residual at order" in window.map_title.text()
    assert window.order_plot.isVisible() and not window.order_note.isVisible()
    assert len(window.order_plot.getPlotItem().listDataItems()) == 4
    # log ticks: plain numbers, far enough apart not to overlap
    ticks = window.order_plot.getAxis("left")._tickLevels[0]
    labels = [text for _, text in ticks]
    assert len(ticks) >= 2 and all("e" not in t and "^" not in t for t in labels)
    vb = window.order_plot.getPlotItem().getViewBox()
    ys = sorted(vb.mapViewToDevice(QtCore.QPointF(1, v)).y() for v, _ in ticks)
    assert min(np.diff(ys)) > QtGui.QFontMetrics(QtWidgets.QApplication.font()).height()
    # the spot panels: every lit point, coloured by its residual
    c = window.state.cloud
    assert len(window.psd_lit.data) == int(c.lit.sum()) > 50
    brushes = {b.color().name() for b in window.psd_lit.data["brush"]}
    assert len(brushes) > 5  # a colour scale, not one colour
    window.mode_box.setCurrentIndex(0)
    assert np.nanmax(window.image.image) <= 1.0 and "light level" in window.map_title.text()
    window.close()


def test_replay_window_says_a_fit_runs_and_where_its_results_went(app, recorded, tmp_path):
    from visnav_lab.gui.app import run_replay_window

    seen = {}

    def on_finished(window):
        seen["log"] = window.log.toPlainText()
        seen["status"] = window.status_label.text()
        seen["phase"] = window.controller.phase

    out = tmp_path / "r.h5"
    result = run_replay_window(recorded, out, ReplayOptions(fit=True, fit_options=SMALL_ORDERS),
                               screenshot=tmp_path / "shot.png", on_finished=on_finished)
    assert result.fit is not None and seen["phase"] == "fitting"
    assert "fitting orders 1:5" in seen["log"]
    assert f"results in {result.fit_dir}" in seen["log"] and (result.fit_dir / "calibration.h5").exists()
    assert str(result.fit_dir) in seen["status"]


def test_state_places_points_by_grid_index(recorded):
    rec = Recording.load(recorded)
    state = LiveState(rec.plan, rec.rig.geometry)
    state.add_row({"grid_index": -1, "roll_deg": 0.0, "pitch_deg": 0.0, "vx": 0.0, "vy": 0.0, "sum": 0.9})
    assert state.filled == 0  # reference visits do not fill the grid
    assert state.cloud.last()[2:4] == pytest.approx((0.0, 0.0), abs=1e-12)  # boresight: the ideal point is the centre
    state.add_row({"grid_index": 10, "roll_deg": -30.0, "pitch_deg": -30.0, "vx": 0.1, "vy": 0.2, "sum": 0.4})
    assert state.light[1, 1] == 0.4 and state.filled == 1
    state.add_row({"grid_index": 11, "roll_deg": -30.0, "pitch_deg": -20.0, "vx": 0.7, "vy": -0.3, "sum": 0.001,
                   "low_signal": 1.0})
    assert len(state.cloud) == 3 and list(state.cloud.lit) == [True, True, False]


def test_state_loads_a_half_done_session(aborted):
    """What ``gui --resume`` shows before Start: every recorded point, 'N recorded, K to go', the file's events."""
    rec = Recording.load(aborted)
    s = read_session(aborted)
    from visnav_lab.sweep.plan import build_plan

    plan = build_plan(s.rig)
    state = LiveState(plan, s.rig.geometry)
    state.load_session(s)
    grid = s.points["grid_index"].astype(int)
    assert state.filled == len(set(grid[grid >= 0])) > 0
    assert state.done == state.recorded_before == len(set(s.points["plan_index"].astype(int))) == rec.n_points
    assert len(state.cloud) == s.n_points
    assert f"{state.done} recorded, {len(plan) - state.done} to go" in state.progress_text()
    assert any("abort" in line for line in state.events) and len(state.events) == len(s.extras["events"]["kind"])


def test_redraw_benchmark_reports_a_rate(app):
    from visnav_lab.gui.bench import redraw_rate

    r = redraw_rate(n=3, n_side=21)
    assert r["cells"] == 441 and r["full_window_hz"] > 0 and r["image_only_hz"] > 0


def test_cli_replay_screenshot(app, recorded, tmp_path):  # app: QImage needs a QGuiApplication
    png = tmp_path / "shot.png"
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    done = subprocess.run([sys.executable, "-m", "visnav_lab", "replay", str(recorded), "--out", str(tmp_path / "r.h5"),
                           "--screenshot", str(png)], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    assert "replay complete: 87 of 87" in done.stdout and png.exists()
    px = png_pixels(png)
    assert colour_count(px) > 50


def test_gui_without_display_is_a_one_line_error(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    done = subprocess.run([sys.executable, "-m", "visnav_lab", "gui", "--emulate"], capture_output=True, text=True,
                          timeout=60, env=env, cwd=tmp_path)
    assert done.returncode == 2 and "--screenshot" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_status_is_honest_when_paused_and_after_an_abort(app, recorded, tmp_path):
    out = tmp_path / "r.h5"
    window = make_window(recorded, out, ReplayOptions(speed=0.5))
    c = window.controller
    window.start_button.click()
    wait_for(app, lambda: window.state.done >= 3 and c.status == "running")
    assert "ETA" in window.progress_label.text() and "ms/point" in window.progress_label.text()
    window.pause_button.click()
    wait_for(app, lambda: c.status == "paused" and window.state.status == "paused")
    assert "ETA" not in window.progress_label.text().replace("no ETA", "")
    assert "paused" in window.status_label.text() and not window.hint_label.isVisible()
    window.abort_button.click()
    wait_for(app, lambda: not c.running and window.state.status == "aborted")
    text = window.progress_label.text()
    assert "ETA" not in text and "ms/point" not in text and "resumable" in text
    n = read_session(out).n_points
    assert f"{n} recorded, {87 - n} to go" in text
    assert window.hint_label.isVisible() and window.state.resume_hint in window.hint_label.text()
    assert f"resume with: {window.state.resume_hint}" in window.log.toPlainText()
    assert "abort button" in window.status_label.text()
    window.close()


def test_closing_mid_run_asks_first(app, recorded, tmp_path):
    out = tmp_path / "r.h5"
    window = make_window(recorded, out, ReplayOptions(speed=0.5))
    c = window.controller
    window.start_button.click()
    wait_for(app, lambda: window.state.done >= 2)
    window.close()  # what the window manager's close button does
    wait_for(app, lambda: window.confirm_box is not None and window.confirm_box.isVisible())
    assert window.isVisible() and c.running and "to go" in window.confirm_box.text()
    window.keep_button.click()
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        app.processEvents()
    assert window.isVisible() and c.running and c.sequencer.state == "running"
    window.close()
    wait_for(app, lambda: window.confirm_box is not None and window.confirm_box.isVisible())
    window.abort_close_button.click()
    wait_for(app, lambda: not window.isVisible(), timeout=30)
    assert not c.running and c.outcome.status == "aborted" and c.outcome.reason == "live view closed"
    assert read_session(out).attrs["status"] == "aborted"


def test_panels_heat_map_axes_are_the_grid_and_the_spot_panel_is_square(app, recorded, tmp_path):
    window = make_window(recorded, tmp_path / "r.h5")
    window.start_button.click()
    wait_for(app, lambda: not window.controller.running and window.state.done == 87)
    (x0, x1), (y0, y1) = window.map_plot.getPlotItem().getViewBox().viewRange()
    r = window._rect
    assert (x0, x1, y0, y1) == pytest.approx((r.left(), r.right(), r.top(), r.bottom()), abs=1e-6)
    assert (x0, x1) == pytest.approx((-45.0, 45.0))  # a -40..40 grid in 10 deg steps: cell edges, nothing past
    px, py = window.psd_plot.getPlotItem().getViewBox().viewPixelSize()
    assert px == pytest.approx(py, rel=0.01)  # equal aspect: one volt is as long on both axes
    # no sweep fit: no order panel at all; the colour bar's quantity is in the map title, not over its ticks
    assert not window.order_box.isVisible()
    assert not window.colorbar.axis.label.isVisible()
    assert "light level" in window.map_title.text()
    # every point is on the spot panels, dark ones hidden on the PSD
    c = window.state.cloud
    assert len(c) == 87 and len(window.psd_lit.data) == int(c.lit.sum())
    assert len(window.focal_dark.data) + len(window.focal_lit.data) == int(np.isfinite(c.column("gx_mm")).sum())
    window.close()


def test_log_ticks_are_plain_numbers():
    from visnav_lab.gui.window import log_ticks

    assert [t for _, t in log_ticks(1.7, 240.0)] == ["3", "10", "30", "100"]
    assert [t for _, t in log_ticks(0.02, 3.0)] == ["0.03", "0.1", "0.3", "1", "3"]
    assert [t for _, t in log_ticks(2.0, 90.0)] == ["2", "5", "10", "20", "50"]
    assert [t for _, t in log_ticks(1.0, 1e6)] == ["1", "10", "100", "1,000", "10,000", "100,000", "1,000,000"]
    assert [t for _, t in log_ticks(5.1, 5.9)] == ["5.1", "5.9"]
    for lo, hi in ((0.02, 3.0), (1.0, 1e6), (5.0, 6.0), (5.1, 5.9)):
        ticks = log_ticks(lo, hi)
        values = [v for v, _ in ticks]
        assert values == sorted(values) and 2 <= len(ticks) <= 8
        assert all("e" not in t for _, t in ticks)


def test_docs_screenshots_are_at_the_laptop_sizes():
    """The user guide's screenshots (python -m visnav_lab.gui.desktop shots docs/), whole screens."""
    import struct

    root = Path(__file__).resolve().parents[1]
    for w, h in ((1366, 768), (1000, 700)):
        png = root / "docs" / f"live-view-{w}x{h}.png"
        assert png.exists(), f"{png}: make it with python -m visnav_lab.gui.desktop shots docs/"
        head = png.read_bytes()[:24]
        assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (w, h)


def test_gui_resume_refuses_before_the_window_opens(aborted, recorded, tmp_path):
    """--resume of a session recorded with another plan, or of a complete one: exit 2, one line, no window."""
    from visnav_lab.errors import VisnavError
    from visnav_lab.gui.app import preload
    from visnav_lab.sweep.plan import build_plan

    rig = read_session(recorded).rig
    with pytest.raises(VisnavError, match="already complete"):
        preload(LiveState(build_plan(rig), rig.geometry), recorded)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(read_session(aborted).attrs["rig_toml"])  # the rig it was recorded with, another --step
    done = subprocess.run([sys.executable, "-m", "visnav_lab", "gui", str(rig_file), "--out", str(aborted), "--resume",
                           "--emulate", "--step", "5", "--screenshot", str(tmp_path / "x.png")],
                          capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == 2 and "the plan differs" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.png").exists()


def drawn_tick_texts(axis) -> list[tuple[QtCore.QRectF, str]]:
    """The tick labels a pyqtgraph axis draws now (it leaves out those that do not fit its width)."""
    image = QtGui.QImage(10, 10, QtGui.QImage.Format.Format_ARGB32)
    painter = QtGui.QPainter(image)
    try:
        _, _, texts = axis.generateDrawSpecs(painter)
    finally:
        painter.end()
    return [(rect, text) for rect, _, text in texts]


@pytest.mark.parametrize("levels", [(0.0018, 0.0023), (0.1, 0.8), (1234.5, 1234.6)])
def test_colour_bar_numbers_are_drawn_whatever_the_span(app, recorded, tmp_path, levels):
    """pyqtgraph's colour bar axis is 45 px wide and silently draws no number that does not fit."""
    window = make_window(recorded, tmp_path / "r.h5")
    lo, hi = levels
    light = window.state.light
    light[:] = np.linspace(lo, hi, light.size).reshape(light.shape)
    window.state.version += 1
    window.redraw()
    window.grab()  # lay out and paint, as on screen
    axis = window.colorbar.axis
    texts = drawn_tick_texts(axis)
    assert len(texts) >= 3, texts
    values = [float(t.replace(",", "")) for _, t in texts]
    assert min(values) >= lo - 1e-9 and max(values) <= hi + 1e-9
    metrics = QtGui.QFontMetrics(axis.font())
    widest = max(metrics.horizontalAdvance(t) for _, t in texts)
    assert axis.width() >= widest + axis.style["tickTextOffset"][0]
    bounds = axis.boundingRect()
    assert all(bounds.contains(rect) for rect, _ in texts)
    window.close()


def test_replay_fit_layout_at_1000x700_gives_the_order_panel_room(app, recorded, tmp_path):
    """Before the fit the order panel only holds a note; it still gets a real share of the height, and the
    side-by-side spot panels are not tall and narrow."""
    window = make_window(recorded, tmp_path / "r.h5", ReplayOptions(fit=True, fit_options=SMALL_ORDERS))
    window.resize(1000, 700)
    window.show_fitted(fit_screen=False)
    window.grab()
    app.processEvents()
    spots, order = window.middle.sizes()
    assert order >= 0.3 * (spots + order), (spots, order)
    for plot in (window.psd_plot, window.focal_plot):
        assert plot.height() <= 1.5 * plot.width(), (plot.width(), plot.height())
    window.close()


def test_closing_during_the_fit_cancels_it_and_writes_nothing(app, recorded, tmp_path):
    """``replay --fit --gui``: the sequencer has finished, the fit runs in a child process; closing asks
    "Cancel the fit?", and confirmed, the window closes within seconds, nothing of the fit written."""
    from visnav_lab.gui.app import replay_window_parts

    out = tmp_path / "r.h5"
    state, controller = replay_window_parts(recorded, out, ReplayOptions(speed=0, fit=True, fit_options=SMALL_ORDERS))
    window = LiveWindow(state, controller, poll_ms=20)
    window.show_fitted()
    window.start_button.click()
    wait_for(app, lambda: controller.status == "fitting", timeout=60)
    window.poll()
    assert "fitting" in window.status_label.text() and window.abort_button.isEnabled()
    window.close()
    wait_for(app, lambda: window.confirm_box is not None and window.confirm_box.isVisible())
    assert window.confirm_box.windowTitle() == "Cancel the fit?" and "replay is complete" in window.confirm_box.text()
    t0 = time.monotonic()
    window.abort_close_button.click()
    wait_for(app, lambda: not window.isVisible(), timeout=30)
    assert time.monotonic() - t0 < 3.0
    assert controller.cancelled == "fitting" and controller.result.fit is None and controller.error is None
    assert read_session(out).attrs["status"] == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]  # no r-fit/, no .r-fit.tmp-*
    assert "fit later with: visnav-lab fit" in "\n".join(state.events)


def test_a_killed_fit_leaves_the_earlier_result_in_place(tmp_path):
    """What ``fit_session`` (temp dir + rename) may leave when its process is killed is undone."""
    from visnav_lab.gui.fitchild import clean_after_kill

    out = tmp_path / "r-fit"
    (tmp_path / ".r-fit.tmp-123").mkdir()
    (tmp_path / ".r-fit.tmp-123" / "calibration.h5").write_bytes(b"half")
    (tmp_path / ".r-fit.old-123").mkdir()  # killed between moving the old result aside and the rename
    (tmp_path / ".r-fit.old-123" / "calibration.h5").write_bytes(b"earlier")
    clean_after_kill(out, 123)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r-fit"]
    assert (out / "calibration.h5").read_bytes() == b"earlier"
