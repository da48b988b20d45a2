"""The trade-off figure labels every point where it can be read: in the saved figure no label
overlaps another label or a marker, and every label lies inside its panel."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.text import Annotation, Text

from visnav_lab.compare.report import tradeoff_figure
from visnav_lab.compare.runner import Comparison, MethodScore

# The scores of ``visnav-lab compare fixtures/sessions/paper_2deg.h5`` (2026-12-15): method, held-out RMS
# x, y (m), model bytes, eval ns/point.  plumb_bob, rational and omnidir_xi1 land almost on one spot.
PAPER_2DEG = [
    ("chebyshev_global_auto", 2.383e-06, 2.725e-06, 6992, 3282),
    ("opencv_plumb_bob", 8.933e-05, 0.0001136, 80, 604.8),
    ("opencv_rational", 8.937e-05, 0.000114, 104, 600),
    ("opencv_thin_prism", 6.654e-05, 0.0001016, 136, 603.3),
    ("opencv_tilted", 6.486e-05, 5.822e-05, 152, 931.4),
    ("opencv_fisheye", 0.000166, 0.0001254, 72, 114.4),
    ("opencv_omnidir_xi1", 8.784e-05, 0.0001123, 72, 581.2),
    ("opencv_fisheye+chebyshev", 1.22e-05, 1.076e-05, 824, 1067),
    ("opencv_plumb_bob+chebyshev", 1.317e-05, 1.157e-05, 832, 1869),
    ("rbf_thin_plate", 2.797e-06, 2.649e-06, 39856, 2.204e+04),
    ("clough_tocher", 2.804e-06, 2.815e-06, 254880, 306.8),
    ("local_3x3_order10", 6.432e-06, 4.806e-06, 9968, 1639),
    ("local_5x5_order6", 4.75e-06, 5.165e-06, 11616, 1037),
    ("local_7x7_order4", 4.807e-06, 4.704e-06, 12736, 1433),
]


def _comparison(rows) -> Comparison:
    scores = [MethodScore(m, x, y, max(x, y) * 3, b, t) for m, x, y, b, t in rows]
    return Comparison(split=None, scores=scores)  # the figure reads the scores only


def _text_box(a: Annotation, renderer):
    """The box of an annotation's text (its extent less its leader line)."""
    a.update_positions(renderer)
    return Text.get_window_extent(a, renderer)


def _boxes_after_saving(fig):
    """Each panel's label boxes and marker centres (pixels) in the figure as saved."""
    fig.savefig(io.BytesIO(), format="png")
    renderer = fig.canvas.get_renderer()
    out = []
    for ax in fig.axes:
        labels = [(a.get_text(), _text_box(a, renderer)) for a in ax.findobj(Annotation)]
        marks = [ax.transData.transform(c.get_offsets())[0] for c in ax.collections if len(c.get_offsets())]
        if labels:
            out.append((ax.get_window_extent(renderer), labels, marks))
    return out


def _clashes(fig) -> list[str]:
    bad = []
    for axbox, labels, marks in _boxes_after_saving(fig):
        for i, (text, bb) in enumerate(labels):
            if bb.x0 < axbox.x0 - 0.5 or bb.x1 > axbox.x1 + 0.5 or bb.y0 < axbox.y0 - 0.5 or bb.y1 > axbox.y1 + 0.5:
                bad.append(f"{text!r} leaves its panel")
            for other, ob in labels[i + 1:]:
                if bb.overlaps(ob):
                    bad.append(f"{text!r} overlaps {other!r}")
            for x, y in marks:
                if bb.x0 < x + 4 and x - 4 < bb.x1 and bb.y0 < y + 4 and y - 4 < bb.y1:
                    bad.append(f"{text!r} covers a marker at ({x:.0f}, {y:.0f})")
    return bad


def test_the_paper_sessions_labels_are_apart_and_inside_their_panels():
    fig = tradeoff_figure(_comparison(PAPER_2DEG))
    assert _clashes(fig) == []
    texts = " ".join(a.get_text() for ax in fig.axes for a in ax.findobj(Annotation))
    for name in ("plumb_bob", "rational", "omnidir_xi1", "rbf_thin_plate", "Chebyshev global (auto)"):
        assert name in texts  # every method still named on the plot


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_crowded_clusters_stay_readable(seed):
    """The same methods, their numbers shifted at random into tighter clusters."""
    rng = np.random.default_rng(seed)
    rows = [(m, x * rng.uniform(0.8, 1.25), y * rng.uniform(0.8, 1.25), int(b * rng.uniform(0.7, 1.4)),
             t * rng.uniform(0.7, 1.4)) for m, x, y, b, t in PAPER_2DEG]
    assert _clashes(tradeoff_figure(_comparison(rows))) == []
