"""Run logs: one MCAP file per run (frames, detections, decisions, plans, servo traffic, errors).

Write with :func:`open_run_log` and ``write(topic, t, obj)``; the bout's
diagram logs itself through :class:`RunLogger`; read with :func:`read_log`.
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
