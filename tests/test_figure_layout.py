"""The figures' fixed margins (report/layout.py, issue 27): no layout engine to run when saved,
and nothing clipped or overlapping: every text inside the figure, no panel's labels over
another panel, the legend beside the panels; and a figure saved in two formats is laid out
once."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.figure  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from pumpdiag_cli.commands import sweep  # noqa: E402
from pumpdiag_cli.commands.compare import oc_figure  # noqa: E402
from pumpdiag_cli.io import figurefiles  # noqa: E402
from pumpdiag_cli.report.plots import measurement_figure, probability_figure, sweep_figure, tradeoff_figure  # noqa: E402
from pumpdiag_cli.report.run_plots import overview_figure, run_figure  # noqa: E402

STATES = ["S0", "S1", "S2", "S3", "S4"]
#: Fault names far longer than the catalogue's, so that the legend must take room.
NAMES = {s: f"a very long fault name number {k} of the test" for k, s in enumerate(STATES)}


def _probabilities(steps: int) -> np.ndarray:
    p = np.full((steps, 5), 0.01)
    p[:, 0] = 0.96
    return p


def _run_figure():
    steps = 80
    # channels whose tick labels are wide: 1e5 ± 3 and 1e-4 scale values
    y = np.column_stack([1e5 + 3 * np.sin(np.arange(steps)), np.linspace(1e-4, 3e-4, steps), np.arange(steps) * 1.0,
                         np.full(steps, 16.5), np.linspace(-2000, 2000, steps)])
    return run_figure([("MM", _probabilities(steps)), ("SVM", _probabilities(steps)), ("SVM-MM", _probabilities(steps))],
                      STATES, 0.95, "a run\nwith a two-line title", y, [(5, 9, 1), (20, 29, -1), (40, 79, 3)],
                      names=NAMES, ramp_spans=[(10, 50)], marks=[{"detection": 12, "isolation": 45}] * 3)


def _overview():
    held = np.zeros((12, 60), dtype=int)
    held[:, 30:] = 2
    ids = [f"pump-{k}-of-the-north-plant-line-{k * 7}" for k in range(12)]
    return overview_figure(held, STATES, ids, "every run", names=NAMES, first_alarm=np.full(12, 25),
                           onset=np.full(12, 20))


FIGURES = {
    "run": _run_figure,
    "overview": _overview,
    "probabilities": lambda: probability_figure([("MM", _probabilities(50)), ("SVM", _probabilities(50))], STATES,
                                                0.95, "figure 7: a title far wider than the figure, " * 4, [(10, 30)],
                                                names=NAMES),
    "measurements": lambda: measurement_figure(np.arange(50), np.random.default_rng(0).normal(size=(50, 5)) * 1e4,
                                               "measured", [(10, 30)]),
    "tradeoff": lambda: tradeoff_figure(pd.DataFrame(
        {"scenario": ["S1"] * 3, "alpha_p": [0.9, 0.95, 1.0], "false_alarm_steps_mean": [0.0, 1.5, 30.0],
         "eps_d_median": [0.4, 0.3, 0.2]})),
    "sweep-alpha": lambda: sweep_figure(pd.DataFrame(
        {"scenario": ["S1"] * 3 + ["S2"] * 3, "alpha_p": [0.9, 0.95, 1.0] * 2,
         **{f"eps_{m}_{q}": np.linspace(0.1, 0.9, 6) + k for k, q in enumerate(("lo", "median", "hi"))
            for m in "di"}})),
    "compare": lambda: oc_figure(pd.DataFrame(
        {"scenario": ["S1"] * 4 + ["S2"] * 4 + ["S3"] * 4, "method": ["CUSUM", "CUSUM", "a long method name", "a long method name"] * 3,
         "arl0": [100.0, 1000.0, 100.0, 5000.0] * 3, "delay_mean": [12.0, 30.0, 8.0, 44.0] * 3}), [200.0, 1000.0]),
    "sweep": lambda: sweep.sweep_figure(pd.DataFrame(
        {"method": ["MM"] * 4 + ["SVM-MM(0.98)"] * 4, "scenario": ["S1", "S1", "S2", "S2"] * 2,
         "variant": ["uncalibrated", "calibrated"] * 4, "plant.noise": [0.01, 0.01, 0.02, 0.02] * 2,
         "value": ["a", "a", "b", "b"] * 2, "false_alarm_steps_mean": np.arange(8.0),
         "eps_d_median": np.linspace(0.1, 0.8, 8), "eps_i_median": np.linspace(0.5, 1.2, 8)}), "plant.noise"),
}


def _texts(fig):
    """Every visible, non-empty text the figure draws: its title and legends' texts, and each
    panel's titles, axis labels, texts and the labels of the ticks in its view."""
    found = [fig._suptitle] + [t for legend in fig.legends for t in legend.get_texts()]
    for ax in fig.axes:
        found += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
        for axis, (lo, hi) in ((ax.xaxis, sorted(ax.get_xlim())), (ax.yaxis, sorted(ax.get_ylim()))):
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if lo - 1e-9 * abs(hi - lo) <= tick.get_loc() <= hi + 1e-9 * abs(hi - lo):
                    found += [tick.label1, tick.label2]
    return [t for t in found if t is not None and t.get_visible() and t.get_text().strip()]


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_a_figure_is_laid_out_when_made_with_every_text_inside_it_and_no_panel_over_another(name):
    fig = FIGURES[name]()
    assert fig.get_layout_engine() is None   # nothing to lay out when it is saved
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    for text in _texts(fig):
        extent = text.get_window_extent(renderer)
        if name == "run" and text.get_text() == "a run\nwith a two-line title":
            assert extent.y1 <= box.y1 + 1
        assert (extent.x0 >= box.x0 - 1 and extent.x1 <= box.x1 + 1 and extent.y0 >= box.y0 - 1
                and extent.y1 <= box.y1 + 1), (name, text.get_text())
    panels = [ax.get_tightbbox(renderer) for ax in fig.axes if ax.get_visible()]
    for i, a in enumerate(panels):   # a panel's labels, title and texts never reach into another's
        for b in panels[i + 1:]:
            overlap = min(a.x1, b.x1) - max(a.x0, b.x0), min(a.y1, b.y1) - max(a.y0, b.y0)
            assert min(overlap) <= 1, (name, a, b)
    for legend in fig.legends:       # a figure legend sits beside or under the panels, inside the figure
        extent = legend.get_window_extent(renderer)
        assert all(extent.x0 >= ax.get_tightbbox(renderer).x1 - 1 or extent.y1 <= ax.get_tightbbox(renderer).y0 + 1
                   for ax in fig.axes if ax.get_visible()), name
        assert extent.x0 >= box.x0 - 1 and extent.x1 <= box.x1 + 1 and extent.y0 >= box.y0 - 1
    plt.close(fig)


def test_a_figure_saved_as_png_and_pdf_is_laid_out_once(tmp_path, monkeypatch):
    """A constrained-layout figure: one layout draw for the first format, then one draw per
    format (the second format must not lay it out again)."""
    draws = []
    real = matplotlib.figure.Figure.draw
    monkeypatch.setattr(matplotlib.figure.Figure, "draw", lambda self, r: (draws.append(1), real(self, r))[1])
    fig, ax = plt.subplots(layout="constrained")
    ax.plot([0, 1], [0, 1])
    with figurefiles.figure_formats(("png", "pdf")):
        written = figurefiles._save_figure_now(fig, tmp_path, "x")
    assert [p.name for p in written] == ["x.png", "x.pdf"] and all(p.stat().st_size for p in written)
    assert len(draws) == 3
    plt.close(fig)
