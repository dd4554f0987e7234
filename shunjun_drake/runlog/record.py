"""What the apps call to log a run: one call per hook, a no-op when no log is open.

* :func:`log_bout` -- in ``make_bout``: the run's setup (robot, calibration,
  detector config, rules, selector timing, camera) and a RunLogger on the
  bout diagram's ports.
* :func:`log_strikes` -- in ``play_bout``: each strike's judgement.
* :func:`log_frame_detections` -- step-by-step tools (the demo's look,
  calibration collection): one frame, its detections and the q they used.
* :func:`log_calibration` -- the calibration in use, and the camera's pose in /tf.

Everything is written to :func:`shunjun_drake.runlog.writer.active_log`.
"""

from __future__ import annotations

import dataclasses

from shunjun_drake.calibration.system import target_to_arm
from shunjun_drake.runlog import topics
from shunjun_drake.runlog.system import add_run_logger
from shunjun_drake.runlog.writer import active_log


def camera_setup(camera) -> dict:
    """/run/setup's camera entry of a CameraSource (or any source with its attributes)."""
    return {"depth": camera.depth_intrinsics.to_dict(), "color": camera.color_intrinsics.to_dict(),
            "scale": [float(s) for s in camera.scale], "rate_hz": float(camera.rate_hz)}


def log_calibration(t: float, calibration) -> None:
    """The Calibration in use on /calibration and the camera's pose on /tf."""
    runlog = active_log()
    if runlog is None or calibration is None:
        return
    runlog.write("/calibration", t, calibration)
    runlog.write("/tf", t, topics.camera_transform(t, calibration.transform()))


def log_bout(builder, *, station, detector, to_arm, selector, planner, calibration, robot,
             options) -> None:
    """Log the bout built in `builder` (see the module docstring); nothing without a log."""
    runlog = active_log()
    if runlog is None:
        return
    runlog.write("/run/setup", 0.0, {
        "kind": "bout", "robot": robot, "calibration": calibration,
        "detector": detector.config, "rules": selector.rules,
        "selector": {"seed": options.seed, "period_s": options.selector_period_s,
                     "rest_s": options.rest_s, "start_s": options.start_s},
        "bout": dataclasses.asdict(options),
        "camera": camera_setup(station.GetSubsystemByName("camera"))})
    runlog.write("/camera/calibration", 0.0, topics.camera_calibration(
        0.0, station.GetSubsystemByName("camera").depth_intrinsics))
    log_calibration(0.0, calibration)
    ports = {"camera_frame": station.GetOutputPort("camera_frame"),
             "targets_C": detector.GetOutputPort("targets_C"),
             "targets_A": to_arm.GetOutputPort("targets_A"),
             "busy": planner.GetOutputPort("busy"),
             "request": selector.GetOutputPort("request"),
             "history": selector.GetOutputPort("history"),
             "plan_figures": planner.GetOutputPort("plan_figures")}
    for name in ("position_commanded", "position_measured", "status"):
        ports[name] = station.GetOutputPort(name)
    add_run_logger(builder, runlog, ports, rules=selector.rules,
                   look_period_s=options.selector_period_s)


def log_strikes(strikes) -> None:
    """Each BoutStrike's judgement on /match/judgement at its start time."""
    runlog = active_log()
    if runlog is None:
        return
    for s in strikes:
        runlog.write("/match/judgement", s.start_s,
                     topics.judgement(s.technique, s.outcome if s.planned else None,
                                      start_s=s.start_s))
    runlog.flush()


def log_frame_detections(t: float, frame, targets_C, *, source: str, camera=None,
                         calibration=None, q=None, config=None, robot=None) -> None:
    """One frame and what was found in it, from a tool that runs step by step.

    `camera` (a CameraSource) describes the frames once per log (/run/setup
    when none was written yet, and /camera/calibration); `calibration` maps the
    targets into A; `config`, `robot` and `q` are what ``detect_targets`` was
    given, so replay can run it again.
    """
    runlog = active_log()
    if runlog is None:
        return
    if camera is not None and not runlog.counts.get("/run/setup"):
        runlog.write("/run/setup", 0.0, {"kind": "steps", "camera": camera_setup(camera)})
        runlog.write("/camera/calibration", t,
                     topics.camera_calibration(t, camera.depth_intrinsics))
    if frame is not None:
        for topic, msg in topics.frame_messages(frame):
            runlog.write(topic, frame.time_s, msg)
    targets_A = ([target_to_arm(x, calibration.transform()) for x in targets_C]
                 if calibration is not None else [])
    message = topics.detections(targets_C, targets_A, source=source,
                                frame_time_s=None if frame is None else frame.time_s, q=q)
    message["config"] = config
    message["robot"] = robot
    message["calibration"] = calibration
    runlog.write("/perception/detections", t, message)
    if targets_A:
        runlog.write("/perception/scene", t, topics.scene_update(t, targets_A))
