"""The rules a session must satisfy, one at a time, through the commands a user runs: deleting the
``checksums`` attribute never switches the checks off, and each value rule of session/validate.py
is its own one-line refusal (exit 2, naming the dataset) in ``check``, ``fit`` and ``replay``."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.corruption import run_all, run_cli

ROOT = Path(__file__).resolve().parents[1]
V2 = ROOT / "fixtures" / "sessions" / "pose_5beacon.h5"
V1 = ROOT / "fixtures" / "sessions" / "paper_2deg_v1.h5"  # format v1, kept as recorded in session 1


def _copy(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:  # h5py rewrites each edited chunk with a valid Fletcher-32
        edit(f)
    return dst


def _one_line(run, path: Path, *names: str) -> str:
    assert run.code == 2, (run.command, run.code, run.err[-1500:])
    assert "Traceback" not in run.err and run.err.count("\n") == 1, run.err
    assert str(path) in run.err and all(n in run.err for n in names), run.err
    return run.err


def _problems(out: str) -> list[str]:
    return [x for x in out.splitlines() if x.startswith("PROBLEM:")]


def test_deleting_the_checksums_attribute_does_not_switch_the_checks_off(tmp_path):
    bare = _copy(V2, tmp_path / "bare.h5", lambda f: f.attrs.__delitem__("checksums"))
    r = run_cli(["check", str(bare)], tmp_path)
    assert r.code == 2 and "result: verified" not in r.out, r.out
    assert any("attribute 'checksums'" in x and "format_version 2" in x for x in _problems(r.out)), r.out
    _one_line(run_cli(["info", str(bare)], tmp_path), bare, "'checksums'")

    def tamper(f):
        del f.attrs["checksums"]
        f.attrs["rig_toml"] = str(f.attrs["rig_toml"]).replace("focal_length_m", "focal_length_m = 0.02\n#")

    tampered = _copy(V2, tmp_path / "tampered.h5", tamper)
    r = run_cli(["check", str(tampered)], tmp_path)
    assert r.code == 2 and any("'rig_toml'" in x and "SHA-256" in x for x in _problems(r.out)), r.out
    rep = run_cli(["repair", str(tampered), "--out", str(tmp_path / "laundered.h5")], tmp_path)
    _one_line(rep, tampered, "'rig_toml'", "not re-checksummed")
    assert not (tmp_path / "laundered.h5").exists()

    # only the attribute gone: every checksum present verifies, so the copy may carry them again (said so)
    fixed = tmp_path / "fixed.h5"
    rep = run_cli(["repair", str(bare), "--out", str(fixed)], tmp_path)
    assert rep.code == 0 and "'checksums' was missing (format_version 2)" in rep.out, rep.out + rep.err
    assert run_cli(["check", str(fixed)], tmp_path).code == 0


def test_a_v1_file_with_rig_sha256_is_not_an_older_file(tmp_path):
    def wrong_rig_sha256(f):
        f.attrs["rig_sha256"] = "0" * 64  # a checksum attribute present, and wrong
    signed = _copy(V1, tmp_path / "signed.h5", wrong_rig_sha256)
    r = run_cli(["check", str(signed)], tmp_path)
    assert r.code == 2, r.out
    assert any("'checksums'" in x and "rig_sha256" in x for x in _problems(r.out)), r.out
    assert any("'rig_toml'" in x and "SHA-256" in x for x in _problems(r.out)), r.out
    assert run_cli(["check", str(V1)], tmp_path).code == 0  # a real older file still verifies its values


def _set(name: str, row: int, value: float):
    def edit(f):
        ds = f["points"][name]
        ds[row] = value
    return edit


RULES = {
    # rule: (edit, the dataset the line must name, words of the rule)
    "roll beyond the limits": (_set("roll_deg", 3, 89.0), "/points/roll_deg", "outside"),
    "beacon not in the rig": (_set("beacon", 2, 7.0), "/points/beacon", "not a beacon id of the rig"),
    "NaN voltage": (_set("vx", 5, np.nan), "/points/vx", "not a finite reading"),
    "timestamp going backwards": (None, "/points/t_end", "timestamps must not decrease"),
    "wrong plan digest": (lambda f: f["plan"].attrs.__setitem__("digest", "ab" * 32), "/plan", "the plan is corrupted"),
    "row count mismatch": (None, "/points/", "the columns disagree"),
}


def _backwards(f):
    t = f["points/t_end"][()]
    k = int(np.flatnonzero(np.isfinite(t))[10])
    f["points/t_start"][k] = t[k - 1] - 10.0  # still a whole point: t_start < t_end
    f["points/t_end"][k] = t[k - 1] - 5.0


def _shorter(f):
    ds = f["points/vy"]
    ds.resize((ds.shape[0] - 3 * 8,))  # more than one point's rows short


@pytest.mark.parametrize("rule", list(RULES))
def test_each_value_rule_is_one_line_in_check_fit_and_replay(tmp_path, rule):
    edit, where, words = RULES[rule]
    edit = {"timestamp going backwards": _backwards, "row count mismatch": _shorter}.get(rule, edit)
    bad = _copy(V2, tmp_path / "bad.h5", edit)
    check, fit, replay = run_all([["check", str(bad)],  # side by side: each only reads the file
                                  ["fit", str(bad), "--orders", "1:2", "--out", str(tmp_path / "fit"), "--quiet"],
                                  ["replay", str(bad), "--out", str(tmp_path / "r.h5")]], tmp_path)
    assert check.code == 2 and "Traceback" not in check.err, check.out + check.err
    probs = _problems(check.out)
    assert probs and where in probs[0] and words in probs[0], check.out
    for r in (fit, replay):
        _one_line(r, bad, where, words)
    assert not (tmp_path / "fit").exists() and not (tmp_path / "r.h5").exists()
