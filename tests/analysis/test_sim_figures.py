"""The run figures against hand-built logs: what they draw is known by construction."""

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from roverbed.analysis.sim_figures import LEGEND_ROVERS, altitude_figure, rover_colors, track_figure
from roverbed.runlog import RunLogWriter, read_log

DT = 0.1


def _log(path, xs, ys, waypoints, starts, z=None):
    """Truth (K, R) of R rovers, their plans; estimates equal to the truth."""
    k, r = xs.shape
    ids = np.arange(1, r + 1)
    wp = np.asarray(waypoints, dtype=float)
    nan = np.full(r, np.nan)
    with RunLogWriter(path) as w:
        w.write("/rover/plan", 0.0, rover=ids, waypoints=wp, count=np.full(r, wp.shape[1]),
                start_x=np.asarray(starts)[:, 0], start_y=np.asarray(starts)[:, 1], start_heading=np.zeros(r),
                speed_mps=np.full(r, 0.25), acceptance_radius_m=np.full(r, 0.1))
        for j in range(k):
            t = j * DT
            extra = {} if z is None else {"z": z[j]}
            w.write("/rover/truth", t, rover=ids, time=np.full(r, t), x=xs[j], y=ys[j], heading=nan, **extra)
    return read_log(path)


def test_a_line_transients_second_panel_is_its_cross_track_in_mm_along_the_line(tmp_path):
    # a line at 30° to x from (1, 1); the rover at distance s along it, d(s) = 60 mm · s e^{-2s} to its left
    a, ang = np.array([1.0, 1.0]), np.radians(30.0)
    u, left = np.array([np.cos(ang), np.sin(ang)]), np.array([-np.sin(ang), np.cos(ang)])
    s = np.linspace(0.0, 8.0, 161)
    d = 0.06 * s * np.exp(-2 * s)
    p = a + s[:, None] * u + d[:, None] * left
    log = _log(tmp_path / "l.mcap", p[:, :1], p[:, 1:], [[a + 9.0 * u]], [a])
    fig = track_figure(log, band_m=0.01)
    top, panel = fig.axes[0], fig.axes[1]
    np.testing.assert_allclose(top.get_lines()[0].get_xdata(), p[:, 0])      # the room-scale path above
    true = panel.get_lines()[0]
    np.testing.assert_allclose(true.get_xdata(), s, atol=1e-12)
    np.testing.assert_allclose(true.get_ydata(), d * 1000.0, atol=1e-9)    # mm, + left
    assert "mm" in panel.get_ylabel() and panel.get_xlabel()
    band = panel.transData.inverted().transform(panel.patches[0].get_verts())[:, 1]   # the shaded band, mm
    assert (band.min(), band.max()) == pytest.approx((-10.0, 10.0))


def test_a_run_of_several_legs_or_rovers_has_no_line_panel(tmp_path):
    x = np.linspace(0, 2, 21)[:, None]
    log = _log(tmp_path / "o.mcap", x, 0 * x, [[(1.0, 0.0), (2.0, 0.0)]], [(0.0, 0.0)])
    assert len(track_figure(log).axes) == 1


def _fleet(tmp_path, n, z=False):
    k = 30
    ang = 2 * np.pi * np.arange(n) / n
    r = np.linspace(5.0, 1.0, k)[:, None]
    xs, ys = 8 + r * np.cos(ang), 8 + r * np.sin(ang)
    wp = np.stack([8 + np.cos(ang), 8 + np.sin(ang)], axis=-1)[:, None, :]
    return _log(tmp_path / f"f{n}.mcap", xs, ys, wp, np.stack([xs[0], ys[0]], axis=-1),
                z=np.full((k, n), 1.5) if z else None)


def test_twenty_rovers_get_distinct_colours_a_colour_bar_and_a_short_legend(tmp_path):
    log = _fleet(tmp_path, 20, z=True)
    fig = track_figure(log)
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend is not None and len(legend.get_texts()) <= 10
    paths = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == 30 and ln.get_linestyle() != "None"]
    assert len(paths) == 20
    assert len({to_rgba(ln.get_color()) for ln in paths}) == 20             # no colour repeats
    assert len(fig.axes) == 2 and "rover" in fig.axes[1].get_ylabel()      # the colour bar names them
    alt = altitude_figure(log)
    assert alt.axes[0].get_legend() is None or len(alt.axes[0].get_legend().get_texts()) <= 10
    assert len({to_rgba(ln.get_color()) for ln in alt.axes[0].get_lines()[:20]}) == 20


def test_a_few_rovers_are_named_once_each_beside_the_axes_and_a_follower_does_not_hide_its_leader(tmp_path):
    # two rovers on the same path (the two-rover octagon): the second drawn thinner, dashed, above the first
    x = np.linspace(0, 5, 30)[:, None]
    log = _log(tmp_path / "two.mcap", np.hstack([x, x]), np.zeros((30, 2)), [[(5.0, 0.0)], [(5.0, 0.0)]],
               [(0.0, 0.0), (0.0, 0.0)])
    ax = track_figure(log).axes[0]
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["rover 1", "rover 2"]
    assert legend.get_bbox_to_anchor().transformed(ax.transAxes.inverted()).x0 >= 1.0   # outside the axes
    first, second = [ln for ln in ax.get_lines() if ln.get_linestyle() != "None" and len(ln.get_xdata()) == 30]
    assert second.get_linewidth() < first.get_linewidth() and second.get_linestyle() != first.get_linestyle()
    assert second.get_zorder() > first.get_zorder()
    assert LEGEND_ROVERS >= 2


@pytest.mark.parametrize("n", [1, 5, 10, 11, 20, 50])
def test_rover_colours_are_distinct(n):
    assert len({to_rgba(c) for c in rover_colors(n)}) == n
