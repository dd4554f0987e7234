"""`shunjun replay`: a run log's frames played back through the diagram, checked against the log.

A bout log (``/run/setup`` kind "bout") is played through the bout's own
perception and strategy::

    LoggedFrames -> TargetDetector -> CameraToArm -> StrikeSelector
                    (q: LoggedSignal)                (busy: LoggedSignal)

with the robot, calibration, detector config, rules and selector timing the
log recorded, and a RunLogger on it that writes the replay's detections and
decisions (to a temporary log, or ``out``). Every logged detection must come
back within ``tolerance_m`` (0.1 mm) in C and in A, and every decision the
same (time, technique, target within the tolerance). A step-by-step log
(the demo's look, calibration collection; kind "steps") is checked frame by
frame with ``detect_targets`` and the q, robot, config and calibration each
detection recorded. ``replay_reproduced_rate`` is the fraction of
detections and decisions reproduced; a log cut short is replayed up to where
it ends, which the result says.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake.calibration import CameraToArm, target_to_arm
from shunjun_drake.calibration.io import Calibration
from shunjun_drake.camera.status import FrameGate
from shunjun_drake.config import from_plain
from shunjun_drake.errors import ConfigError
from shunjun_drake.perception import DetectorConfig, TargetDetector, detect_targets
from shunjun_drake.robot import RobotParams
from shunjun_drake.rules import MatchRules
from shunjun_drake.runlog.playback import TIME_TOLERANCE_S, LoggedFrames, LoggedSignal
from shunjun_drake.runlog.reader import Segment, read_log
from shunjun_drake.runlog.system import add_run_logger
from shunjun_drake.runlog.writer import RunLog
from shunjun_drake.strategy import StrikeSelector

#: Detections reproduce when every position is within this [m].
TOLERANCE_M = 1e-4


@dataclass
class ReplayResult:
    detections: int = 0
    detections_reproduced: int = 0
    decisions: int = 0
    decisions_reproduced: int = 0
    max_error_m: float = 0.0
    mismatches: list = field(default_factory=list)   # the first few, in words
    log_end: str = ""
    log_complete: bool = True
    replayed_to_s: float = math.nan

    @property
    def rate(self) -> float:
        n = self.detections + self.decisions
        return (self.detections_reproduced + self.decisions_reproduced) / n if n else math.nan

    def figures(self) -> dict:
        return {"replay_reproduced_rate": self.rate, "detections": self.detections,
                "detections_reproduced": self.detections_reproduced,
                "decisions": self.decisions, "decisions_reproduced": self.decisions_reproduced,
                "max_position_error_mm": round(self.max_error_m * 1e3, 6),
                "replayed_to_s": self.replayed_to_s, "log_complete": self.log_complete,
                "log_end": self.log_end, "mismatches": self.mismatches[:5]}


def _load(schema, plain, what: str, path):
    if plain is None:
        raise ConfigError(f"{path}: the log's /run/setup has no {what}")
    return from_plain(schema, plain, f"{path} /run/setup {what}")


def replay(path, *, detector_config: DetectorConfig | None = None, out=None,
           tolerance_m: float = TOLERANCE_M) -> ReplayResult:
    """Replay the log at `path` (see the module docstring); `detector_config` replaces the
    logged one (to see what a change would have done)."""
    data = read_log(path)
    segments = [s for s in data.segments() if s.setup.get("camera")]
    if not segments:
        raise ConfigError(f"{path}: no segment with camera frames (/run/setup with a camera), "
                          f"so there is nothing to replay (the log {data.end.describe()})")
    result = ReplayResult(log_end=data.end.describe(), log_complete=data.end.complete)
    bouts = 0
    for segment in segments:
        if segment.setup.get("kind") == "bout":
            replay_out = out if out and not bouts else (
                None if not out else Path(out).with_suffix(f".{bouts}.mcap"))
            _replay_bout(segment, result, detector_config, replay_out, tolerance_m)
            bouts += 1
        elif segment.setup.get("kind") == "steps":
            _replay_steps(segment, result, detector_config, tolerance_m)
    return result


# --------------------------------------------------------------------------
def _replay_bout(data: Segment, result: ReplayResult, detector_config, out, tolerance_m):
    path, setup, frames = data.log.path, data.setup, data.frames()
    robot = _load(RobotParams, setup.get("robot"), "robot", path)
    calibration = _load(Calibration, setup.get("calibration"), "calibration", path)
    config = detector_config or _load(DetectorConfig, setup.get("detector"), "detector", path)
    rules = _load(MatchRules, setup.get("rules"), "rules", path)
    sel = setup["selector"]
    depth, color, scale = data.camera()
    detections = [m for m in data.topic("/perception/detections")
                  if m.data.get("source") == "diagram"]
    busy = data.topic("/strategy/busy")
    qs = [m for m in detections if m.data.get("q_rad") is not None]

    builder = DiagramBuilder()
    camera = builder.AddNamedSystem("camera", LoggedFrames(
        frames, depth=depth, color=color, rate_hz=setup["camera"]["rate_hz"], scale=scale))
    q_source = builder.AddNamedSystem("position_measured", LoggedSignal(
        [m.t for m in qs], [m.data["q_rad"] for m in qs], size=5))
    busy_source = builder.AddNamedSystem("busy", LoggedSignal(
        [m.t for m in busy], [[float(m.data["busy"])] for m in busy], size=1))
    detector = builder.AddNamedSystem("target_detector", TargetDetector(config, robot=robot))
    T = calibration.transform()
    x_ac = builder.AddNamedSystem("X_AC", ConstantValueSource(AbstractValue.Make(
        RigidTransform(RotationMatrix(T.R.T), T.camera_position_A()))))
    builder.Connect(camera.GetOutputPort("point_cloud_C"), detector.GetInputPort("point_cloud_C"))
    builder.Connect(q_source.get_output_port(), detector.GetInputPort("position_measured"))
    builder.Connect(x_ac.get_output_port(), detector.GetInputPort("X_AC"))
    to_arm = CameraToArm.AddToBuilder(builder, calibration,
                                      targets_C_port=detector.GetOutputPort("targets_C"))
    selector = builder.AddNamedSystem("strike_selector", StrikeSelector(
        rules, seed=sel["seed"], period_s=sel["period_s"], rest_s=sel["rest_s"],
        start_s=sel["start_s"], offset_s=sel.get("offset_s", 0.0)))
    # The bout's FrameGate as it was set (targets from fresh frames only; on hardware only
    # just after a frame): without it the selector would decide on frames the bout's did not.
    bout = setup.get("bout", {})
    gate = builder.AddNamedSystem("frame_gate", FrameGate(
        max_age_s=bout.get("max_frame_age_s", 0.5), decide_within_s=bout.get("decide_within_s")))
    builder.Connect(camera.GetOutputPort("camera_frame"), gate.GetInputPort("camera_frame"))
    builder.Connect(to_arm.GetOutputPort("targets_A"), gate.GetInputPort("targets"))
    builder.Connect(gate.GetOutputPort("targets"), selector.GetInputPort("targets_A"))
    builder.Connect(busy_source.get_output_port(), selector.GetInputPort("busy"))

    with tempfile.TemporaryDirectory(prefix="shunjun_replay_") as tmp:
        out_path = Path(out) if out else Path(tmp) / "replay.mcap"
        with RunLog(out_path, command="replay", overwrite=True,
                    info={"replay_of": str(path)}) as replay_log:
            add_run_logger(builder, replay_log, {
                "camera_frame": camera.GetOutputPort("camera_frame"),
                "targets_C": detector.GetOutputPort("targets_C"),
                "targets_A": to_arm.GetOutputPort("targets_A"),
                "busy": busy_source.get_output_port(),
                "request": selector.GetOutputPort("request"),
                "history": selector.GetOutputPort("history"),
                "position_measured": q_source.get_output_port()},
                rules=rules, look_period_s=sel["period_s"],
                look_offset_s=sel.get("offset_s", 0.0), servo_period_s=0.0, frames=False)
            diagram = builder.Build()
            end = max([m.t for m in detections] + [m.t for m in data.topic("/strategy/decision")]
                      + [camera.end_time_s])
            simulator = Simulator(diagram)
            simulator.Initialize()
            simulator.AdvanceTo(end + sel["period_s"] + TIME_TOLERANCE_S)
        replayed = read_log(out_path)
    result.replayed_to_s = end + data.offset_s
    _compare_detections(detections, replayed.topic("/perception/detections"), result,
                        tolerance_m)
    # A decision is logged at the look after it is made: the replay's own that the log
    # could not hold (the run ended or was cut short before that look) are not counted.
    last_look = max((m.t for m in busy), default=-math.inf)
    _compare_decisions(data.topic("/strategy/decision"), replayed.topic("/strategy/decision"),
                       result, tolerance_m, until_s=last_look - sel["period_s"])


def _replay_steps(data: Segment, result: ReplayResult, detector_config, tolerance_m):
    frames = data.frames()
    times = np.array([f.time_s for f in frames])
    logged, again = [], []
    for m in data.topic("/perception/detections"):
        d = m.data
        i = int(np.argmin(np.abs(times - d.get("frame_time_s", math.nan)))) if len(times) else 0
        if not len(times) or not abs(times[i] - d.get("frame_time_s", math.nan)) < 1e-6:
            continue
        frame = frames[i]
        config = detector_config or (from_plain(DetectorConfig, d["config"], "log detections")
                                     if d.get("config") else None)
        robot = from_plain(RobotParams, d["robot"], "log detections") if d.get("robot") else None
        calibration = (from_plain(Calibration, d["calibration"], "log detections")
                       if d.get("calibration") else None)
        X_AC = None
        if d.get("self_removal") and calibration is not None and robot is not None:
            T = calibration.transform()
            X_AC = RigidTransform(RotationMatrix(T.R.T), T.camera_position_A())
        found = detect_targets(frame.point_cloud_C, config, robot=robot,
                               q=None if X_AC is None else np.array(d["q_rad"]), X_AC=X_AC)
        found_A = ([target_to_arm(x, calibration.transform()) for x in found]
                   if calibration is not None else [])
        logged.append(m)
        again.append(_Msg(m.t, {"targets_C": [{"kind": x.kind, "position_C": list(x.position_C)}
                                              for x in found],
                                "targets_A": [{"kind": x.kind, "position_A": list(x.position_A)}
                                              for x in found_A]}))
        result.replayed_to_s = m.t + data.offset_s
    _compare_detections(logged, again, result, tolerance_m)


@dataclass
class _Msg:
    t: float
    data: dict


def _targets_match(a: list, b: list, key: str, tolerance_m: float) -> tuple[bool, float]:
    """Same kinds in the same order and every position within the tolerance; the worst error."""
    if [x["kind"] for x in a] != [x["kind"] for x in b]:
        return False, math.inf
    worst = 0.0
    for x, y in zip(a, b):
        worst = max(worst, float(np.linalg.norm(np.array(x[key], float)
                                                - np.array(y[key], float))))
    return worst <= tolerance_m, worst


def _compare_detections(logged, replayed, result: ReplayResult, tolerance_m):
    times = np.array([m.t for m in replayed])
    for m in logged:
        result.detections += 1
        i = int(np.argmin(np.abs(times - m.t))) if len(times) else -1
        if i < 0 or abs(times[i] - m.t) > 1e-6:
            result.mismatches.append(f"t={m.t:.3f} s: no detection in the replay")
            continue
        r = replayed[i].data
        ok_C, err_C = _targets_match(m.data["targets_C"], r["targets_C"], "position_C",
                                     tolerance_m)
        ok_A, err_A = _targets_match(m.data["targets_A"], r["targets_A"], "position_A",
                                     tolerance_m)
        if math.isfinite(max(err_C, err_A)):
            result.max_error_m = max(result.max_error_m, err_C, err_A)
        if ok_C and ok_A:
            result.detections_reproduced += 1
        else:
            result.mismatches.append(
                f"t={m.t:.3f} s: logged {[x['kind'] for x in m.data['targets_C']]}, replayed "
                f"{[x['kind'] for x in r['targets_C']]} (worst {min(err_C, err_A) * 1e3:.3f} mm)")


def _same_time(a, b) -> bool:
    """Two time stamps (or None) equal to the log's precision (ns, after segment offsets)."""
    return a is None and b is None or None not in (a, b) and abs(a - b) <= 1e-6


def _compare_decisions(logged, replayed, result: ReplayResult, tolerance_m, until_s=math.inf):
    again = {m.data["request_id"]: m.data for m in replayed}
    for m in logged:
        result.decisions += 1
        d, r = m.data, again.get(m.data["request_id"])
        if (r is not None and r["technique"] == d["technique"]
                and abs(r["time_s"] - d["time_s"]) <= 1e-6
                and _same_time(r.get("frame_time_s"), d.get("frame_time_s"))
                and np.linalg.norm(np.subtract(r["target_A"], d["target_A"])) <= tolerance_m):
            result.decisions_reproduced += 1
        else:
            result.mismatches.append(
                f"decision {d['request_id']} ({d['technique']} at {d['time_s']:.3f} s): replay "
                + ("made none" if r is None else f"chose {r['technique']} at {r['time_s']:.3f} s"))
    extra = sorted(k for k in set(again) - {m.data["request_id"] for m in logged}
                   if again[k]["time_s"] <= until_s + 1e-6)
    if extra:
        result.decisions += len(extra)
        result.mismatches.append(f"the replay made decisions the log has not: {extra}")
