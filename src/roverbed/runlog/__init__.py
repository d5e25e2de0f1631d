"""Run logs: every run — simulated or live — recorded as an MCAP file, the format robotics tools
(Foxglove, the mcap CLI) open. Metrics and figures are computed from the record.

A log holds messages on topics. Each message is one time step of one kind of data for a set of
rovers: ``{"t": seconds, "rover": [ids…], <field>: [per-rover values…], …}`` — arrays have the
rover axis first. The batch topics (``/rover/truth``, ``/rover/sensor``, ``/rover/fix``,
``/rover/estimate``, ``/rover/command``: one message per sensor window with all rovers) are binary
columns, protobuf with one packed field per field, the time stamps and the true and estimated
positions the float64 values, the rest float32 (:attr:`roverbed.runlog.schema.Topic.single`;
:mod:`roverbed.runlog._proto`; ``RunLogWriter(encoding="json")`` or a scenario's
``[record] encoding = "json"`` writes them as JSON instead, rounded to 1e-6 by the simulator); every
other topic is JSON, for people to read. :func:`read_log` reads both, so older all-JSON logs read
as they did. The topics and their fields are declared once, with each field's unit and
meaning, in :mod:`roverbed.runlog.schema`; the writer refuses any other message, so what is
written is what is declared (a test holds this table equal to the declaration):

    /run             once: what ran (the scenario's text, seed and settings)
                     one value each; by simulator, base: name, description, scenario, seed, mode,
                       duration_s, sensor_rate_hz, loop_period_s, law, kv, tau_s, max_intercept_rad,
                       vehicle, designed_for_width_m, live, t0_epoch_s, fleet; optional: record_every
    /rover/plan      once: the plans as dispatched
                     per rover; by simulator, base: waypoints, count, start_x, start_y, start_heading,
                       speed_mps, acceptance_radius_m; optional: footprint_radius_m
    /rover/truth     true poses of simulated vehicles (also of a live run's simulated world)
                     per rover; by simulator, base: time, x, y, heading; optional: z
    /rover/sensor    receiver samples (when the scenario records them)
                     per rover; by simulator: time, sweep
    /rover/fix       position fixes
                     per rover; by simulator: time, x, y, z, status, cov_xx_mm2, cov_xy_mm2, cov_yy_mm2
    /rover/estimate  the onboard estimator's output, each control step
                     per rover; by simulator, base: time, x, y, vx, vy, heading
    /rover/command   the commands and the guidance state, each control step
                     per rover; by simulator, base: time, v, dv, heading_desired, cross_track, target,
                       done; optional: command
    /fleet/state     live: the rovers' states as reported
                     per rover; by base: time, mode, health, fix_age, reason, estop_t, battery_v,
                       motors_enabled, stalled, bumped, robot_fault
    /fleet/command   live: a command seen on the network
                     one value each; by base: action, target, seq
    /fleet/event     live: rovers joining, plans sent, messages rejected
                     one value each; by base: event
    /planner/update  a new plan for one rover, from the planner (or the experimenter) during the run
                     one value each; by simulator, base: rover, revision, waypoints, speed, start_time
    /planner/error   the planner raised or answered wrongly; the rovers were stopped
                     one value each; by simulator, base: error
    /onboard/error   the rovers' control law raised or answered wrongly; the rovers were stopped
                     one value each; by simulator: error
    /rover/contact   pairs of rovers whose footprints began or ceased to overlap (true poses: at the simulator's window start, or as a live world reports them); one message per time, a pair per element
                     one value each; by simulator, base: event, rover_a, rover_b, separation_m,
                       contact_distance_m
    /robot/odometry  a robot driven open loop: its odometry as it reports it, and the command in force
                     one value each; by drive: time, x, y, heading, v, w, v_cmd, dv_cmd, segment,
                       battery_v, fault

Beside them, every log from the simulator and the base holds the same run as Foxglove's 3D panel
draws it — ``/foxglove/scene``, ``/foxglove/tf``, ``/foxglove/trails``, Foxglove's own
schemas (:mod:`roverbed.runlog.foxglove`); :func:`read_log` leaves them out.

Writing is streamed: messages go into compressed chunks (ZSTD, or LZ4: the simulator's default,
``[record] compression``), and :meth:`RunLogWriter.flush` closes the chunk in progress and
flushes the file, so a run killed half-way leaves a log that :func:`read_log` reads up to its last
flush. Reading is tolerant: a log from an older roverbed,
with fields or topics the declaration no longer has, reads as it was written. A message roverbed
never writes (not a JSON object with a finite time ``t``, a declared field of the wrong type or
shape) is refused, naming the file, the topic and the message.
"""

from . import schema
from ._reader import RunLog, read_log
from ._writer import FORMAT_VERSION, RunLogWriter
from .schema import SchemaError, Topic, TOPICS

__all__ = ["RunLogWriter", "RunLog", "read_log", "FORMAT_VERSION", "SchemaError", "Topic", "TOPICS", "schema"]
