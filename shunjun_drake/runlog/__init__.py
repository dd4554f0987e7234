"""Run logs: one MCAP file per run (frames, detections, decisions, plans, servo traffic, errors).

Adding to the log, one call each (all no-ops when no log is open):

* ``write(topic, t, obj)`` -- from anywhere: a dict or dataclass (a JSON
  channel, its schema from topics.SCHEMAS or ``RunLog.add_topic``) or a
  protobuf message (Foxglove's schemas) at run time ``t`` [s];
* ``log_port(builder, port, topic)`` -- any output port of a diagram being
  built, every period or when it changes;
* ``add_run_logger(builder, active_log(), ports)`` -- the standard ports
  (system.LOGGER_INPUTS: frames, detections, decisions, plans, servos).

Commands open the log (``open_run_log``; cli/log.py); a step with its own
clock starts a segment (``active_log().new_segment(name)``). Read with
:func:`read_log` (cut-short files too); topics.py lists the topics.
"""

from shunjun_drake.runlog.reader import LogEnd, LogMessage, RunLogData, read_log
from shunjun_drake.runlog.record import (
    log_bout,
    log_calibration,
    log_planned_strike,
    log_station,
    log_station_frame,
    log_strikes,
)
from shunjun_drake.runlog.system import (
    LOGGER_INPUTS,
    PortLogger,
    RunLogger,
    add_run_logger,
    log_port,
)
from shunjun_drake.runlog.topics import SCHEMAS, to_plain
from shunjun_drake.runlog.writer import RunLog, active_log, open_run_log, write
