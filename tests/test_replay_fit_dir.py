"""Where ``replay --fit`` writes its fit: one rule (``ReplayOptions.fit_dir``) for the CLI task and
the live view's "fit later with" command."""

from __future__ import annotations

import shlex
from pathlib import Path

from visnav_lab.calib.fit import FitOptions
from visnav_lab.replay.task import ReplayOptions


def test_the_fit_goes_beside_the_replayed_session_unless_fit_out_says_otherwise(tmp_path):
    out = tmp_path / "runs" / "paper_2deg-replay.h5"
    assert ReplayOptions().fit_dir(out) == tmp_path / "runs" / "paper_2deg-replay-fit"
    assert ReplayOptions().fit_dir(str(out)) == tmp_path / "runs" / "paper_2deg-replay-fit"
    assert ReplayOptions().fit_dir(Path("a.b.h5")) == Path("a.b-fit")
    assert ReplayOptions(fit_out=tmp_path / "elsewhere").fit_dir(out) == tmp_path / "elsewhere"


def test_the_live_views_fit_later_command_names_the_same_directory(tmp_path):
    from visnav_lab.gui.app import fit_command

    out = tmp_path / "s-replay.h5"
    for opts in (ReplayOptions(fit=True, fit_options=FitOptions(orders=(2, 9))),
                 ReplayOptions(fit=True, fit_out=tmp_path / "my fit", fit_options=FitOptions(orders=(2, 9)))):
        words = shlex.split(fit_command(out, opts))
        assert words[:3] == ["visnav-lab", "fit", str(out)]
        assert Path(words[words.index("--out") + 1]) == opts.fit_dir(out)
        assert words[words.index("--orders") + 1] == "2:9"
