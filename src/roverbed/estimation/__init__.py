"""State estimation (thesis 2.1–2.2, 4.2.2): steady-state gains, the thesis's loop, the time-stamped
filter, heading. Pure numerics on batches of rovers.

Layout: a state is ``x`` (R, 4) = ``[px, py, vx, vy]`` (m, m/s), a covariance (R, 4, 4) in that order;
measured positions are floor coordinates (R, 2) or (R, K, 2) (a z column is ignored) with covariance
(..., 2, 2). One rover is a batch of one.

Gains (eq. 2.9–2.11; eq. 2.12 replaced by ``L = A Lc``, see :mod:`._gains`)::

    g = steady_state_gains(period=0.2, q=1.0, r=0.1)      # g.lc (current), g.l (prediction)
    frequency_response(g, omega)                          # (W, 2) complex: p̂/y, v̂/y (Figure 2-1)

Thesis mode — what a lockstep simulator calls on every call of a rover's estimator loop::

    s = thesis_loop_new(R)
    s, tick = thesis_loop_tick(s, t_now, latest_t, latest_pos, g)   # latest sample (R,), (R, 2)
    tick.x_hat, tick.ran, tick.took                                 # (R, 4), (R,), (R,)

It regulates itself to ``g.period`` by the clock, reads the latest sample, drops it when the call is
more than 0.025 s late, and steps by a fixed δ (:func:`fixed_step`, :func:`prediction_step`).

Time-stamped mode — samples in, predictions out::

    s = track_new(R)
    s, rep = update(s, t, pos, cov, q)        # K samples a rover: t (R, K), pos (R, K, 2), cov (R, K, 2, 2)
    x, P = predict(s, t_now, q)               # (R, 4), (R, 4, 4) at any time; s is unchanged
    innovation_health(nis, used)              # NIS consistency over a window of rep.nis / rep.used

``q`` is the acceleration spectral density (m²/s³); :func:`thesis_equivalent_accel_psd` gives the one
with the thesis's bandwidth. Heading: :func:`heading_from_velocity`, :func:`heading_from_receivers`,
:func:`min_trusted_speed`.
"""

from ._gains import THESIS_PERIOD, THESIS_QK, THESIS_RK, SteadyStateGains, frequency_response, steady_state_gains
from ._heading import (DEFAULT_MAX_HEADING_SIGMA, HeadingEstimate, heading_from_receivers, heading_from_velocity,
                       min_trusted_speed)
from ._model import process_noise_cwna, process_noise_velocity, transition
from ._thesis import (THESIS_TOLERANCE, ThesisLoopState, ThesisTick, fixed_step, prediction_step, thesis_loop_new,
                      thesis_loop_tick)
from ._timestamped import (InnovationHealth, SampleStatus, TrackState, UpdateReport, gate_threshold,
                           innovation_health, predict, thesis_equivalent_accel_psd, track_new, update)

__all__ = ["DEFAULT_MAX_HEADING_SIGMA", "HeadingEstimate", "InnovationHealth", "SampleStatus", "SteadyStateGains",
           "THESIS_PERIOD", "THESIS_QK", "THESIS_RK", "THESIS_TOLERANCE", "ThesisLoopState", "ThesisTick",
           "TrackState", "UpdateReport", "fixed_step", "frequency_response", "gate_threshold",
           "heading_from_receivers", "heading_from_velocity", "innovation_health", "min_trusted_speed", "predict",
           "prediction_step", "process_noise_cwna", "process_noise_velocity", "steady_state_gains",
           "thesis_equivalent_accel_psd", "thesis_loop_new", "thesis_loop_tick", "track_new", "transition",
           "update"]
