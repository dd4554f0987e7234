"""What the apps call to log a run: one call per hook, a no-op when no log is open.

* :func:`log_bout` -- in ``make_bout``: a segment with the run's setup (robot,
  calibration, detector config, rules, selector timing, camera) and a
  RunLogger on the bout diagram's ports.
* :func:`log_station` -- a diagram that drives the station without the bout
  (``shunjun run``): servo traffic and the camera's frames.
* :func:`log_station_frame` -- step-by-step tools (the demo's look,
  calibration collection): the station's frame now, what ``detect_targets``
  finds in it and everything it was given, so replay can run it again.
* :func:`log_planned_strike` -- a decision and its plan made step by step.
* :func:`log_strikes` -- each strike's judgement.
* :func:`log_calibration` -- the calibration in use, and the camera's pose in /tf.

Everything is written to :func:`shunjun_drake.runlog.writer.active_log`.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from shunjun_drake.calibration.system import target_to_arm
from shunjun_drake.perception.detector import detect_targets
from shunjun_drake.runlog import topics
from shunjun_drake.runlog.system import add_run_logger
from shunjun_drake.runlog.writer import RunLog, active_log


def camera_setup(camera) -> dict:
    """/run/setup's camera entry of a CameraSource (or any source with its attributes)."""
    return {"depth": camera.depth_intrinsics.to_dict(), "color": camera.color_intrinsics.to_dict(),
            "scale": [float(s) for s in camera.scale], "rate_hz": float(camera.rate_hz)}


def _camera(station):
    has = getattr(station, "has_camera", None)
    return station.GetSubsystemByName("camera") if has and has() else None


def _setup(runlog: RunLog, kind: str, camera=None, *, segment: str = "", **fields) -> None:
    """Start a segment (named `segment`, default `kind`) with its /run/setup (and the
    camera's calibration)."""
    offset = runlog.new_segment(segment or kind)
    runlog.write("/run/setup", 0.0, {"kind": kind, "time_offset_s": offset, **fields,
                                     "camera": camera_setup(camera) if camera else None})
    if camera is not None:
        runlog.write("/camera/calibration", 0.0,
                     topics.camera_calibration(offset, camera.depth_intrinsics))


def log_calibration(t: float, calibration) -> None:
    """The Calibration in use on /calibration and the camera's pose on /tf."""
    runlog = active_log()
    if runlog is None or calibration is None:
        return
    runlog.write("/calibration", t, calibration)
    runlog.write("/tf", t, topics.camera_transform(t + runlog.offset_s, calibration.transform()))


def log_bout(builder, *, station, detector, to_arm, selector, planner, calibration, robot,
             options) -> None:
    """Log the bout built in `builder` (see the module docstring); nothing without a log."""
    runlog = active_log()
    if runlog is None:
        return
    _setup(runlog, "bout", _camera(station), robot=robot, calibration=calibration,
           detector=detector.config, rules=selector.rules,
           selector={"seed": options.seed, "period_s": options.selector_period_s,
                     "offset_s": options.selector_offset_s,
                     "rest_s": options.rest_s, "start_s": options.start_s,
                     "choice": options.selector.choice},
           bout=dataclasses.asdict(options))
    log_calibration(0.0, calibration)
    ports = {"camera_frame": station.GetOutputPort("camera_frame"),
             "targets_C": detector.GetOutputPort("targets_C"),
             "targets_A": to_arm.GetOutputPort("targets_A"),
             "busy": planner.GetOutputPort("busy"),
             "request": selector.GetOutputPort("request"),
             "history": selector.GetOutputPort("history"),
             "choice": selector.GetOutputPort("choice"),
             "plan_figures": planner.GetOutputPort("plan_figures")}
    for name in ("position_commanded", "position_measured", "status"):
        ports[name] = station.GetOutputPort(name)
    servo_period = getattr(station.scenario.servos, "period_s", 0.0) if station.hardware \
        else 0.0  # hardware only: on the simulated station an event would add steps
    add_run_logger(builder, runlog, ports, rules=selector.rules,
                   look_period_s=options.selector_period_s,
                   look_offset_s=options.selector_offset_s, camera=_camera(station),
                   command_period_s=servo_period)


def log_station(builder, station, *, servo_period_s: float = 0.02, segment: str = "station",
                **setup) -> None:
    """Log the station's servo traffic (and camera frames, when it has a camera) in
    `builder`, in the segment `segment`: a new one (`setup` in its /run/setup) unless the
    run is in it already (a match played on the clock it was planned on)."""
    runlog = active_log()
    if runlog is None:
        return
    camera = _camera(station)
    if runlog.segment != segment:
        _setup(runlog, "station", camera, segment=segment, **setup)
    ports = {name: station.GetOutputPort(name)
             for name in ("position_commanded", "position_measured", "status")}
    if camera is not None:
        ports["camera_frame"] = station.GetOutputPort("camera_frame")
    add_run_logger(builder, runlog, ports, servo_period_s=servo_period_s, camera=camera,
                   look_period_s=1.0 / camera.rate_hz if camera is not None else 1.0)


def log_station_frame(station, context, *, source: str, config=None, robot=None,
                      calibration=None) -> None:
    """The station's camera frame in `context`, the servo angles, and the targets
    ``detect_targets`` finds with `config` (and, given `robot` and `calibration`, with our
    arm removed, as the look does), in a segment named `source`."""
    runlog = active_log()
    if runlog is None:
        return
    camera = _camera(station)
    if camera is None:
        return
    if runlog.segment != source:
        _setup(runlog, "steps", camera, segment=source, source=source)
        log_calibration(0.0, calibration)
    frame = station.GetOutputPort("camera_frame").Eval(station.GetMyContextFromRoot(context))
    q = np.array(station.GetOutputPort("position_measured").Eval(
        station.GetMyContextFromRoot(context)))
    X_AC = None
    if robot is not None and calibration is not None:
        T = calibration.transform()
        X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
    found = detect_targets(frame.point_cloud_C, config, robot=robot,
                           q=q if X_AC is not None else None, X_AC=X_AC)
    t = context.get_time()
    for topic, msg in topics.frame_messages(frame, depth=camera.depth_intrinsics,
                                            scale=camera.scale,
                                            stamp_s=frame.time_s + runlog.offset_s):
        runlog.write(topic, frame.time_s, msg)
    targets_A = ([target_to_arm(x, calibration.transform()) for x in found]
                 if calibration is not None else [])
    message = topics.detections(found, targets_A, source=source, frame_time_s=frame.time_s,
                                q=q)
    message.update(time_offset_s=runlog.offset_s, config=config, robot=robot,
                   calibration=calibration, self_removal=X_AC is not None)
    runlog.write("/perception/detections", t, message)
    if targets_A:
        runlog.write("/perception/scene", t, topics.scene_update(t + runlog.offset_s, targets_A))


def log_planned_strike(t: float, request, outcome, *, history, allowed, seen,
                       segment: str = "match") -> None:
    """A strike planned step by step (the open-loop match): the decision and the plan (a
    StrikePlan, or an Unreachable) at match time `t`, in the segment `segment`."""
    runlog = active_log()
    if runlog is None:
        return
    if runlog.segment != segment:
        _setup(runlog, segment)
    runlog.write("/strategy/decision", t, topics.decision(request, history, set(seen), allowed,
                                                           time_s=t))
    ok = hasattr(outcome, "trajectory")
    status = SimpleNamespace(request_id=request.request_id, ok=ok,
                             message="planned" if ok else outcome.message, start_time_s=t,
                             plan=outcome if ok else None, unreachable=None if ok else outcome)
    runlog.write("/planning/plan", t, topics.plan(status))


def log_strikes(strikes, *, segment: str | None = None) -> None:
    """Each strike's judgement on /match/judgement at its start time: BoutStrike or any
    row with ``technique``, ``start_s`` and ``outcome`` (None: not struck), in the
    segment `segment` (a step with its own clock; default the current one)."""
    runlog = active_log()
    if runlog is None:
        return
    if segment is not None and runlog.segment != segment:
        runlog.new_segment(segment)
    for s in strikes:
        outcome = s.outcome if getattr(s, "planned", True) else None
        runlog.write("/match/judgement", s.start_s,
                     topics.judgement(s.technique, outcome, start_s=s.start_s))
    runlog.flush()
