"""The report's multi-panel figures, drawn from a real nav_eval summary: no two titles
(the figure's and each panel's) overlap, and every title lies inside the figure."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from nav_eval.report.plots import plot_headroom, plot_prior_gain, plot_sr_spl
from tests.test_report import nav_dir  # noqa: F401  (a real nav_eval summary)


def _titles(fig: Any) -> list[tuple[str, Any]]:
    """Every visible, non-empty title of the figure with its box on the drawn canvas."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    texts = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title]
    return [(t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_visible() and t.get_text()]


def _drawn(monkeypatch: pytest.MonkeyPatch, draw: Any) -> Any:
    """The figure a plot function made (kept open: its close is deferred to the test)."""
    import matplotlib.pyplot as plt

    before = set(plt.get_fignums())
    monkeypatch.setattr(plt, "close", lambda *_: None)
    draw()
    made = sorted(set(plt.get_fignums()) - before)
    assert len(made) == 1
    return plt.figure(made[0])


@pytest.mark.slow
@pytest.mark.parametrize("which", ["sr_spl_seed", "sr_spl_objectnav", "prior_gain", "headroom"])
def test_no_two_titles_overlap(nav_dir: tuple[Path, dict[str, Any]], tmp_path: Path,  # noqa: F811
                               monkeypatch: pytest.MonkeyPatch, which: str) -> None:
    import matplotlib.pyplot as plt

    _, summary = nav_dir
    draws = {"sr_spl_seed": lambda: plot_sr_spl(summary, "seed", tmp_path / "a.png"),
             "sr_spl_objectnav": lambda: plot_sr_spl(summary, "objectnav", tmp_path / "a.png"),
             "prior_gain": lambda: plot_prior_gain(summary, tmp_path / "a.png"),
             "headroom": lambda: plot_headroom(summary, tmp_path / "a.png")}
    fig = _drawn(monkeypatch, draws[which])
    try:
        titles = _titles(fig)
        assert len(titles) >= 2, titles
        width, height = fig.canvas.get_width_height()
        for text, box in titles:
            assert box.x0 >= -1 and box.y0 >= -1 and box.x1 <= width + 1 and box.y1 <= height + 1, (text, box)
        for i, (a, box_a) in enumerate(titles):
            for b, box_b in titles[i + 1:]:
                assert not box_a.overlaps(box_b), (a, b)
    finally:
        monkeypatch.undo()
        plt.close(fig)
