"""Session files (format v1) and CSV import: round trips and one clear error per problem."""

import json

import h5py
import numpy as np
import pytest

from visnav_lab.cli import main
from visnav_lab.errors import VisnavError
from visnav_lab.rig import load_rig
from visnav_lab.session import COLUMNS, FORMAT_NAME, SessionWriter, read_session
from visnav_lab.session.csv_import import read_points_csv

HEADER = "roll_deg,pitch_deg,yaw_deg,vx,vy,sum"


def write_csv(path, rows, header=HEADER):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_writer_reader_round_trip(tmp_path, points_2deg):
    out = tmp_path / "s.h5"
    with SessionWriter(out, load_rig(), source="test") as w:
        w.append(points_2deg)
    s = read_session(out)
    assert s.n_points == len(points_2deg["vx"])
    for name in COLUMNS:
        assert np.array_equal(s.points[name], points_2deg[name], equal_nan=True)
    assert s.attrs["format"] == FORMAT_NAME and s.attrs["format_version"] == 1
    assert s.rig.geometry == load_rig().geometry
    with h5py.File(out) as f:
        assert f["points/roll_deg"].attrs["unit"] == "deg"


def test_optional_columns_default_when_absent(tmp_path):
    out = tmp_path / "s.h5"
    with SessionWriter(out, load_rig()) as w:
        w.append({k: np.array([0.0, 1.0]) for k in ("roll_deg", "pitch_deg", "yaw_deg", "vx", "vy", "sum")})
    s = read_session(out)
    assert np.isnan(s.points["vx_std"]).all() and (s.points["n_samples"] == 1).all()


def test_failed_write_leaves_nothing(tmp_path):
    out = tmp_path / "s.h5"
    with pytest.raises(ValueError):
        with SessionWriter(out, load_rig()) as w:
            w.append({"vx": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []


def test_the_writer_touches_the_disk_only_at_commit(tmp_path, points_2deg):
    """Built in memory: an earlier file at the path stays as it was (byte for byte) until the
    commit replaces it, and no temporary file exists meanwhile."""
    out = tmp_path / "s.h5"
    out.write_bytes(b"the earlier session")
    with SessionWriter(out, load_rig(), source="test") as w:
        w.append(points_2deg)
        assert out.read_bytes() == b"the earlier session" and sorted(tmp_path.iterdir()) == [out]
    assert read_session(out).n_points == len(points_2deg["vx"])
    assert sorted(tmp_path.iterdir()) == [out]


def test_a_commit_that_cannot_rename_names_the_path_and_leaves_nothing(tmp_path, points_2deg):
    out = tmp_path / "s.h5"
    out.mkdir()
    (out / "keep").write_text("x")
    w = SessionWriter(out, load_rig())
    w.append(points_2deg)
    with pytest.raises(VisnavError, match=r"s\.h5: cannot write it: "):
        w.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"] and (out / "keep").read_text() == "x"


def test_foreign_and_broken_files_are_refused(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(VisnavError, match="junk.h5: not an HDF5 file"):
        read_session(junk)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(VisnavError, match="foreign.h5: not a visnav-lab session"):
        read_session(foreign)
    with pytest.raises(VisnavError, match="session file not found"):
        read_session(tmp_path / "missing.h5")


def test_newer_format_version_is_refused(tmp_path, points_2deg):
    out = tmp_path / "s.h5"
    with SessionWriter(out, load_rig()) as w:
        w.append(points_2deg)
    with h5py.File(out, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(VisnavError, match="format version 99 is not supported"):
        read_session(out)


def test_csv_reads_required_and_optional_columns(tmp_path):
    p = write_csv(tmp_path / "a.csv", ["1,2,0,0.1,0.2,0.5,0.001,0.002,10"], HEADER + ",vx_std,vy_std,n_samples")
    cols = read_points_csv(p)
    assert cols["pitch_deg"][0] == 2.0 and cols["n_samples"][0] == 10.0


@pytest.mark.parametrize(
    "rows, header, match",
    [
        (["1,2,0,0.1,abc,0.5"], HEADER, r"a\.csv:2: column 'vy': not a number: 'abc'"),
        (["1,2,0,0.1,0.2,0.5", "1,2,0,nan,0.2,0.5"], HEADER, r"a\.csv:3: column 'vx': nan is not a finite"),
        (["1,2,0,0.1,0.2"], HEADER, r"a\.csv:2: 5 fields, header has 6"),
        (["1,2,0,0.1,0.2"], "roll_deg,pitch_deg,yaw_deg,vx,vy", r"a\.csv:1: missing required column\(s\) sum"),
        (["1,2,0,0.1,0.2,0.5"], HEADER.replace("sum", "summ"), r"unknown column 'summ' \(did you mean 'sum'\?\)"),
        ([], HEADER, "no data rows"),
    ],
)
def test_bad_csv_names_file_line_and_column(tmp_path, rows, header, match):
    p = write_csv(tmp_path / "a.csv", rows, header)
    with pytest.raises(VisnavError, match=match):
        read_points_csv(p)


def test_import_cli_writes_nothing_on_a_bad_row(tmp_path, capsys):
    p = write_csv(tmp_path / "a.csv", ["1,2,0,0.1,0.2,0.5", "3,4,0,0.1,x,0.5"])
    out = tmp_path / "s.h5"
    assert main(["import", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a.csv:3: column 'vy'" in err
    assert not out.exists() and sorted(x.name for x in tmp_path.iterdir()) == ["a.csv"]


def test_import_cli_round_trip(tmp_path, capsys):
    p = write_csv(tmp_path / "a.csv", ["1,2,0,0.1,0.2,0.5", "3,4,0,-0.1,0.25,0.4"])
    out = tmp_path / "s.h5"
    assert main(["import", str(p), "--out", str(out)]) == 0
    s = read_session(out)
    assert np.array_equal(s.points["pitch_deg"], [2.0, 4.0]) and s.attrs["source"] == "import:a.csv"
    assert "2 points" in capsys.readouterr().out


def test_a_short_or_non_numeric_column_is_named(tmp_path, points_2deg):
    out = tmp_path / "s.h5"
    with SessionWriter(out, load_rig()) as w:
        w.append(points_2deg)
    with h5py.File(out, "a") as f:
        f["points/sum"].resize((10,))
    with pytest.raises(VisnavError, match=r"/points/sum: has 10 rows, other columns 2601"):
        read_session(out)
    with h5py.File(out, "a") as f:
        del f["points/sum"]
        f["points/sum"] = np.array([b"x"] * 2601)
    with pytest.raises(VisnavError, match=r"/points/sum: not a 1-D numeric column"):
        read_session(out)


def test_session_metadata_from_the_rig_and_note_through_sweep_resume_and_info(tmp_path):
    """[session] operator/sensor_id/notes and --note: stored at creation, a resume's note and an
    operator change are accepted (logged), ``info`` shows them all."""
    import signal
    import subprocess
    import sys

    rig_text = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [-20.0, 20.0, 2.0]
pitch_deg = [-2.0, 2.0, 2.0]
samples_per_point = 2
settle_s = 0.05

[session]
operator = "alice"
sensor_id = "VN-007"
notes = "new lens, mount re-shimmed"
"""
    rig = tmp_path / "rig.toml"
    rig.write_text(rig_text)
    out = tmp_path / "s.h5"
    cli = [sys.executable, "-m", "visnav_lab"]
    proc = subprocess.Popen(cli + ["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "20",
                                   "--note", "first light\nsecond line"], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stderr.readline().startswith("sweep: 1/63")  # recording: stop it
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    rig.write_text(rig_text.replace('"alice"', '"bob"'))
    done = subprocess.run(cli + ["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "400", "--resume",
                                 "--note", "resumed after lunch"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    info = subprocess.run(cli + ["info", str(out)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    lines = info.stdout.splitlines()
    meta = json.loads(read_session(out).attrs["metadata"])
    first = meta["history"][0]["until_point"]
    assert meta["operator"] == "bob" and meta["history"] == [{"operator": "alice", "until_point": first}] and first >= 1
    assert lines[5:10] == [f"operator: bob (was alice until the resume at point {first})", "sensor id: VN-007",
                           "note: new lens, mount re-shimmed", "note: first light\\nsecond line",
                           "note: resumed after lunch (on resume)"]
    s = read_session(out)
    messages = [m.decode() for m in s.extras["events"]["message"]]
    assert "accepted on resume: [session] operator: recorded 'alice', now 'bob'" in messages
    assert "bob" in s.attrs["rig_toml"]  # today's rig text, the old one in rig_history


def test_a_session_whose_rig_has_keys_this_version_no_longer_knows_still_reads(tmp_path):
    """A rig key renamed or removed after recording (here an old [sweep] key and a whole section)
    must not make the session unreadable: info, replay and fit read it, info names what was ignored."""
    import shutil
    import subprocess
    import sys

    from visnav_lab.files import sha256_text

    old = tmp_path / "old.h5"
    shutil.copy("fixtures/sessions/pose_5beacon.h5", old)
    with h5py.File(old, "r+") as h:  # as an older visnav-lab would have written it (its checksum too)
        text = h.attrs["rig_toml"].replace("[sweep]", "[sweep]\nsettle_timeout_s = 3.0", 1) + "\n[retired]\nx = 1\n"
        h.attrs["rig_toml"] = text
        h.attrs["rig_sha256"] = sha256_text(text)
    with pytest.raises(VisnavError, match=r"unknown section \[retired\]"):
        from visnav_lab.rig import parse_rig

        parse_rig(text, "today's parser, strict")  # what a rig file typed by a user still gets
    cli = [sys.executable, "-m", "visnav_lab"]
    info = subprocess.run(cli + ["info", str(old)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "rig: recorded keys this version no longer knows (ignored): [retired], [sweep] settle_timeout_s" \
        in info.stdout.splitlines()
    replay = subprocess.run(cli + ["replay", str(old), "--out", str(tmp_path / "r.h5")], capture_output=True,
                            text=True, timeout=120)
    assert replay.returncode == 0 and "replay complete: 169 of 169 points" in replay.stdout, replay.stderr
    fit = subprocess.run(cli + ["fit", str(old), "--out", str(tmp_path / "fit"), "--orders", "1:3", "--folds", "2", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert fit.returncode == 0, fit.stderr
    assert (tmp_path / "fit" / "calibration.h5").is_file()


def test_a_recorded_rig_with_an_unknown_device_role_or_driver_still_reads(tmp_path):
    """A stored [devices.camera] (a role this version has not got) and driver "esp300" (a driver name it
    does not know): info reads the session and lists both as ignored; a typed rig is still refused."""
    import shutil
    import subprocess
    import sys

    from visnav_lab.files import sha256_text
    from visnav_lab.rig import parse_rig

    old = tmp_path / "old.h5"
    shutil.copy("fixtures/sessions/pose_5beacon.h5", old)
    with h5py.File(old, "r+") as h:
        text = (h.attrs["rig_toml"] + '\n[devices.camera]\ndriver = "uvc"\nurl = "/dev/video0"\n'
                '\n[devices.gimbal]\ndriver = "esp300"\nurl = "/dev/ttyUSB0"\n')
        h.attrs["rig_toml"] = text
        h.attrs["rig_sha256"] = sha256_text(text)
    with pytest.raises(VisnavError, match=r"unknown device role \[devices.camera\]"):
        parse_rig(text, "typed")
    assert read_session(old).rig.devices["gimbal"].driver == "esp300"
    info = subprocess.run([sys.executable, "-m", "visnav_lab", "info", str(old)], capture_output=True, text=True,
                          timeout=60)
    assert info.returncode == 0, info.stderr
    assert ("rig: recorded keys this version no longer knows (ignored): [devices.camera], "
            "[devices.gimbal] driver 'esp300' (no such driver in this version)") in info.stdout.splitlines()


def test_damaged_metadata_fails_check_and_info_says_it_is_unreadable(tmp_path, capsys):
    """The root metadata (operator, sensor id, notes) carries its SHA-256: an edited or truncated text is
    reported by check naming the attribute, and info says "metadata unreadable" instead of dropping it."""
    from visnav_lab.cli import main

    rig = tmp_path / "rig.toml"
    rig.write_text('[geometry]\nfocal_length_m = 0.01\nbeacon_m = [1.5716, 0, 0]\n\n[sweep]\n'
                   'roll_deg = [0.0, 2.0, 2.0]\npitch_deg = [0.0, 2.0, 2.0]\nsamples_per_point = 2\nsettle_s = 0.01\n'
                   '\n[session]\noperator = "alice"\nsensor_id = "VN-007"\n')
    out = tmp_path / "s.h5"
    assert main(["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "400", "--note", "first"]) == 0
    assert main(["check", str(out)]) == 0
    assert "session metadata (SHA-256 verified)" in capsys.readouterr().out
    with h5py.File(out, "r+") as h:
        h.attrs["metadata"] = h.attrs["metadata"].replace("alice", "mallory")
    assert main(["check", str(out)]) != 0
    got = capsys.readouterr()
    assert "/ attribute 'metadata': fails its SHA-256 (metadata_sha256): corrupted" in got.out + got.err
    assert main(["info", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("metadata unreadable: root attribute 'metadata' fails its SHA-256") for line in lines)
    assert not any("mallory" in line or line.startswith("operator:") for line in lines)
    with h5py.File(out, "r+") as h:  # an unsigned file with a truncated text: unreadable, not silently dropped
        del h.attrs["metadata_sha256"]
        h.attrs["metadata"] = '{"operator": "ali'
    assert main(["info", str(out)]) == 0
    assert "metadata unreadable: root attribute 'metadata' not JSON (corrupted)" in capsys.readouterr().out


def test_repair_drops_damaged_metadata_instead_of_signing_it(tmp_path, capsys):
    from visnav_lab.cli import main

    rig = tmp_path / "rig.toml"
    rig.write_text('[geometry]\nfocal_length_m = 0.01\nbeacon_m = [1.5716, 0, 0]\n\n[sweep]\n'
                   'roll_deg = [0.0, 2.0, 2.0]\npitch_deg = [0.0, 2.0, 2.0]\nsamples_per_point = 2\nsettle_s = 0.01\n'
                   '\n[session]\noperator = "alice"\n')
    out = tmp_path / "s.h5"
    assert main(["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "400"]) == 0
    with h5py.File(out, "r+") as h:
        h.attrs["metadata"] = h.attrs["metadata"].replace("alice", "mallory")
    fixed = tmp_path / "fixed.h5"
    assert main(["repair", str(out), "--out", str(fixed)]) == 0
    capsys.readouterr()
    assert "metadata" not in read_session(fixed).attrs
    assert main(["check", str(fixed)]) == 0
