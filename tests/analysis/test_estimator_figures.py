from types import SimpleNamespace

import numpy as np


def _run(rate_hz, n=60):
    """A 5 Hz loop reading a receiver of ``rate_hz``: one rover, steady velocity (0.25, 0) m/s."""
    ticks = (np.arange(n) * 0.2)[None]
    x = np.zeros((1, n, 4))
    x[..., 2] = 0.25
    return SimpleNamespace(ticks=ticks, sample_t=(np.arange(4 * n) / rate_hz)[None], read_t=ticks.copy(),
                           rate_hz=rate_hz, truth_v=np.tile([0.25, 0.0], (1, n, 1)), thesis_x=x, ts_x=x)


def test_both_panels_of_the_spike_figure_say_what_their_x_axis_is():
    from roverbed.analysis.estimator_figures import spikes_figure

    fig = spikes_figure(_run(5.0), _run(20.0), window=10.0)
    assert [("time" in ax.get_xlabel()) for ax in fig.axes] == [True, True]
