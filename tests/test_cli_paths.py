"""Steps off the README's path, through the CLI: rig given either way, exit statuses, CSV import
variants, ``info`` of a calibration file, ``export`` back to CSV."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from visnav_lab.cli import main
from visnav_lab.session import read_session

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "fixtures" / "sessions" / "paper_2deg.h5"
CALIBRATION = ROOT / "calib_results" / "paper_2deg" / "calibration.h5"
PAPER_RIG = ROOT / "fixtures" / "rigs" / "paper.toml"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def rig_with_devices(tmp_path: Path, gimbal_url: str, psd_url: str, psd: str = "kpa101") -> Path:
    return write(tmp_path / "lab.toml", PAPER_RIG.read_text() + f"""
[devices.gimbal]
driver = "esp301"
url = "{gimbal_url}"
timeout_s = 1.0

[devices.psd]
driver = "{psd}"
url = "{psd_url}"
timeout_s = 1.0
""")


# -- item 3: the rig positionally or as --rig -------------------------------------------------------


@pytest.fixture(scope="module")
def lab():
    from visnav_lab.virtual_lab import VirtualLab

    with VirtualLab(tcp=True, time_scale=50.0) as lab:
        yield lab


@pytest.mark.parametrize("spelling", ["positional", "option"])
def test_devices_probe_takes_the_rig_either_way(tmp_path, capsys, lab, spelling):
    rig = str(rig_with_devices(tmp_path, lab.gimbal_url, lab.psd_url))
    argv = ["devices", "probe", rig] if spelling == "positional" else ["devices", "probe", "--rig", rig]
    assert main(argv + ["--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["role"] for r in rows] == ["gimbal", "psd"] and all(r["ok"] for r in rows)
    assert rows[0]["info"]["model"] == "ESP301"


def test_two_different_rigs_are_an_error(tmp_path, capsys):
    a, b = write(tmp_path / "a.toml", PAPER_RIG.read_text()), write(tmp_path / "b.toml", PAPER_RIG.read_text())
    assert main(["devices", "probe", str(a), "--rig", str(b)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "two rig files given" in err and "a.toml" in err and "b.toml" in err


def test_a_required_rig_names_both_spellings():
    import argparse

    from visnav_lab.cli.devices import add_rig_argument, rig_argument
    from visnav_lab.errors import VisnavError

    p = argparse.ArgumentParser()
    add_rig_argument(p, "rig")
    assert rig_argument(p.parse_args(["--rig", "a.toml"]), required="plan") == "a.toml"
    assert rig_argument(p.parse_args(["a.toml", "--rig", "a.toml"]), required="plan") == "a.toml"
    with pytest.raises(VisnavError, match=r"plan needs a rig file: visnav-lab plan RIG.toml \(or --rig RIG.toml\)"):
        rig_argument(p.parse_args([]), required="plan")


def test_import_takes_the_rig_either_way(tmp_path, capsys):
    text = PAPER_RIG.read_text().replace("focal_length_m = 0.01", "focal_length_m = 0.0125")
    rig = write(tmp_path / "other.toml", text)
    csv = write(tmp_path / "a.csv", "roll_deg,pitch_deg,yaw_deg,vx,vy,sum\n1,2,0,0.1,0.2,0.5\n")
    assert main(["import", str(csv), str(rig), "--out", str(tmp_path / "p.h5")]) == 0
    assert main(["import", str(csv), "--rig", str(rig), "--out", str(tmp_path / "o.h5")]) == 0
    for name in ("p.h5", "o.h5"):
        assert read_session(tmp_path / name).rig.geometry.focal_length_m == 0.0125


def test_emulate_takes_the_rig_positionally(tmp_path):
    rig = write(tmp_path / "lab.toml", PAPER_RIG.read_text())
    proc = subprocess.Popen([sys.executable, "-m", "visnav_lab", "emulate", str(rig), "--tcp"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        assert info["rig"] == str(rig)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        proc.stdout.close()
        proc.stderr.close()


# -- item 4: exit statuses ------------------------------------------------------------------------------


def test_probe_of_an_unreachable_port_exits_2_naming_it(tmp_path, capsys):
    rig = rig_with_devices(tmp_path, str(tmp_path / "no-such-port"), "socket://127.0.0.1:9")
    assert main(["devices", "probe", str(rig)]) == 2
    cap = capsys.readouterr()
    assert "gimbal: esp301 at" in cap.out and "no answer" in cap.out
    assert cap.err.count("\n") == 1
    assert "2 of 2 devices did not answer" in cap.err and "no-such-port" in cap.err and "127.0.0.1:9" in cap.err


def test_probe_in_a_subprocess_exits_2(tmp_path):
    rig = rig_with_devices(tmp_path, str(tmp_path / "gone"), str(tmp_path / "gone2"))
    r = subprocess.run([sys.executable, "-m", "visnav_lab", "devices", "probe", str(rig)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("visnav-lab: error:")


# -- item 8: CSV import ------------------------------------------------------------------------------------


def test_import_defaults_yaw_and_ignores_case(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", "Roll_Deg, PITCH_DEG ,VX,Vy,Sum\n1,2,0.1,0.2,0.5\n3,4,-0.1,0.25,0.4\n")
    out = tmp_path / "s.h5"
    assert main(["import", str(csv), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "no yaw_deg column: every row taken at yaw_deg = 0" in cap.err
    s = read_session(out)
    assert np.array_equal(s.points["yaw_deg"], [0.0, 0.0]) and np.array_equal(s.points["pitch_deg"], [2.0, 4.0])
    assert np.array_equal(s.points["vx"], [0.1, -0.1])


def test_missing_column_error_lists_the_columns_found(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", "roll_deg,pitch_deg,vx,vy\n1,2,0.1,0.2\n")
    assert main(["import", str(csv), "--out", str(tmp_path / "s.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "a.csv:1: missing required column(s) sum; columns found: roll_deg, pitch_deg, vx, vy" in err
    assert not (tmp_path / "s.h5").exists()


def test_semicolon_file_with_decimal_commas_is_read(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", "roll_deg;pitch_deg;yaw_deg;vx;vy;sum\n1;2;0;0,125;-0,25;0,5\n")
    out = tmp_path / "s.h5"
    assert main(["import", str(csv), "--out", str(out)]) == 0
    assert "semicolon-separated" in capsys.readouterr().err
    s = read_session(out)
    assert s.points["vx"][0] == 0.125 and s.points["vy"][0] == -0.25 and s.points["sum"][0] == 0.5


def test_a_decimal_comma_in_a_comma_file_is_explained(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", 'roll_deg,pitch_deg,yaw_deg,vx,vy,sum\n1,2,0,"0,1",0.2,0.5\n')
    assert main(["import", str(csv), "--out", str(tmp_path / "s.h5")]) == 2
    err = capsys.readouterr().err
    assert "a.csv:2: column 'vx': not a number: '0,1' (a decimal comma?" in err


EMPTY = "roll_deg,pitch_deg,yaw_deg,vx,vy,sum\n1,2,0,0.1,0.2,0.5\n3,4,0,,0.2,0.5\n5,6,0,0.1,0.2,0.5\n7,8,0,0.1,0.2,\n"


def test_empty_cells_rejected_naming_every_row(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", EMPTY)
    out = tmp_path / "s.h5"
    assert main(["import", str(csv), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "a.csv:3: column 'vx': empty cell; 2 rows have empty cells (lines 3, 5)" in err
    assert "--empty-cells skip" in err and not out.exists()


def test_empty_cells_skipped_and_counted(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", EMPTY)
    out = tmp_path / "s.h5"
    assert main(["import", str(csv), "--out", str(out), "--empty-cells", "skip"]) == 0
    cap = capsys.readouterr()
    assert "skipped 2 row(s) with an empty cell (lines 3, 5)" in cap.err and "2 points" in cap.out
    assert np.array_equal(read_session(out).points["roll_deg"], [1.0, 5.0])


# -- item 9: info of a calibration file, export ----------------------------------------------------------


def test_info_describes_a_calibration_file(capsys):
    assert main(["info", str(CALIBRATION)]) == 0
    out = capsys.readouterr().out
    assert "calibration: " in out and "order: 30 (496 coefficients per axis); fitted orders 1..40" in out
    assert "domain: Vx -0.7691 .. 0.7551" in out
    assert "source session: " in out and "paper_2deg.h5" in out
    assert "points: 1656 of 2601 used (dropped: 942 dark, 3 outlier)" in out
    assert "statistics at order 30: fit std x 1.94 um" in out


def test_info_still_describes_a_session(capsys):
    assert main(["info", str(SESSION)]) == 0
    assert "points: 2601" in capsys.readouterr().out


def test_info_of_a_foreign_hdf5_file_is_one_line(tmp_path, capsys):
    import h5py

    with h5py.File(tmp_path / "x.h5", "w") as f:
        f.attrs["format"] = "something else"
    assert main(["info", str(tmp_path / "x.h5")]) == 2
    assert "not a visnav-lab session" in capsys.readouterr().err


def test_export_then_import_gives_the_same_points(tmp_path, capsys):
    out_csv = tmp_path / "s.csv"
    assert main(["export", str(SESSION), "--csv", str(out_csv)]) == 0
    assert "2601 rows" in capsys.readouterr().out
    assert main(["import", str(out_csv), "--out", str(tmp_path / "back.h5")]) == 0
    a, b = read_session(SESSION).points, read_session(tmp_path / "back.h5").points
    for name in ("roll_deg", "pitch_deg", "yaw_deg", "vx", "vy", "sum", "vx_std", "vy_std", "n_samples", "beacon"):
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_export_of_a_sweep_session_keeps_its_sweep_columns(tmp_path, capsys):
    from visnav_lab.tasks.sweep import SweepOptions, run_sweep

    rig = write(tmp_path / "r.toml", "[geometry]\nfocal_length_m = 0.01\nbeacon_m = [1.5716, 0, 0]\n"
                "[sweep]\nroll_deg = [-4, 4, 4]\npitch_deg = [-4, 4, 4]\nsamples_per_point = 2\nsettle_s = 0.01\n")
    from visnav_lab.rig import load_rig

    session = tmp_path / "sw.h5"
    assert run_sweep(load_rig(rig), session, SweepOptions(emulate=True, time_scale=100.0),
                     handle_signals=False).status == "complete"
    out_csv = tmp_path / "sw.csv"
    assert main(["export", str(session), "--csv", str(out_csv)]) == 0
    header = out_csv.read_text().splitlines()[0].split(",")
    assert header[:6] == ["roll_deg", "pitch_deg", "yaw_deg", "vx", "vy", "sum"]
    assert {"plan_index", "grid_index", "t_start", "t_end", "roll_meas_deg"} <= set(header)
    capsys.readouterr()
    assert main(["import", str(out_csv), "--out", str(tmp_path / "back.h5")]) == 0
    assert "left out the sweep-only column(s)" in capsys.readouterr().err
    assert np.array_equal(read_session(tmp_path / "back.h5").points["vx"], read_session(session).points["vx"])


def test_export_refuses_to_overwrite_its_source(tmp_path, capsys):
    import shutil

    s = shutil.copy(SESSION, tmp_path / "s.h5")
    assert main(["export", str(s), "--csv", str(s)]) == 2
    assert "is the session file itself" in capsys.readouterr().err
    assert read_session(s).n_points == 2601


def test_the_same_rig_spelled_two_ways_is_one_rig(tmp_path, monkeypatch):
    from visnav_lab.cli.devices import rig_argument

    monkeypatch.chdir(tmp_path)
    write(tmp_path / "lab.toml", PAPER_RIG.read_text())
    args = type("Args", (), {"rig": "lab.toml", "rig_option": "./lab.toml"})()
    assert rig_argument(args) == "lab.toml"


def test_columns_differing_only_in_case_are_refused(tmp_path, capsys):
    csv = write(tmp_path / "dup.csv", "roll_deg,pitch_deg,vx,VX,vy,sum\n1,2,0.1,0.2,0.3,1\n")
    assert main(["import", str(csv), "--out", str(tmp_path / "s.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "appears twice" in err and "vx" in err and "VX" in err
    assert not (tmp_path / "s.h5").exists()


def test_demo_refuses_a_bad_orders_range_before_sweeping(tmp_path):
    done = subprocess.run([sys.executable, "-m", "visnav_lab", "demo", "--orders", "5:3", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "LO <= HI" in done.stderr and not (tmp_path / "d").exists()


@pytest.mark.parametrize("spelling", ["positional", "option"])
def test_plan_takes_the_rig_either_way(spelling, capsys):
    rig = str(PAPER_RIG)
    argv = ["plan", rig] if spelling == "positional" else ["plan", "--rig", rig]
    assert main(argv + ["--no-observability"]) == 0
    assert "points: 10201" in capsys.readouterr().out


def test_sweep_without_a_rig_names_both_spellings(tmp_path, capsys):
    assert main(["sweep", "--out", str(tmp_path / "s.h5"), "--emulate"]) == 2
    err = capsys.readouterr().err
    assert "sweep needs a rig file" in err and "--rig RIG.toml" in err and not (tmp_path / "s.h5").exists()


def test_export_to_an_unwritable_place_names_the_users_path(tmp_path, capsys):
    session = Path(__file__).resolve().parents[1] / "fixtures" / "sessions" / "paper_2deg.h5"
    out = tmp_path / "missing" / "x.csv"
    assert main(["export", str(session), "--csv", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out}: cannot write it" in err and ".tmp-" not in err


# -- nits: one-line output, plurals, tab separators ----------------------------------------------------


def test_import_says_one_point_and_a_tab_is_not_a_separator(tmp_path, capsys):
    csv = write(tmp_path / "a.csv", "roll_deg,pitch_deg,vx,vy,sum\n1,2,0.1,0.2,0.5\n")
    out = tmp_path / "d.h5"
    assert main(["import", str(csv), "--out", str(out)]) == 0
    assert f"wrote {out}: 1 point\n" in capsys.readouterr().out
    tsv = write(tmp_path / "t.csv", "roll_deg\tpitch_deg\tvx\tvy\tsum\n1\t2\t0.1\t0.2\t0.5\n")
    assert main(["import", str(tsv), "--out", str(tmp_path / "t.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{tsv}:1: the header has tabs and no commas: a tab is not a separator" in err


def test_info_of_a_rig_file_says_session_or_calibration(capsys):
    assert main(["info", str(PAPER_RIG)]) == 2
    assert "not an HDF5 file (expected a visnav-lab session or calibration file)" in capsys.readouterr().err


def test_probe_of_an_unreachable_port_names_the_device_and_url_once(tmp_path, capsys):
    rig = rig_with_devices(tmp_path, str(tmp_path / "no-such-port"), "socket://127.0.0.1:9")
    assert main(["devices", "probe", str(rig)]) == 2
    for line in capsys.readouterr().out.splitlines():
        url = str(tmp_path / "no-such-port") if line.startswith("gimbal") else "socket://127.0.0.1:9"
        assert line.count(url) == 1 and line.count(" at ") == 1, line
