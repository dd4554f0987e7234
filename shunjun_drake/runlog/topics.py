"""The run log's topics, their JSON schemas and the encoders (pure functions) that fill them.

Topics (log time = run time [s]; JSON unless a Foxglove schema is named):

=============================  ==========================================================
``/run/info``                  command, format version, wall clock at the start, options
``/run/setup``                 what replay needs: robot, calibration, detector config,
                               rules, selector timing, camera intrinsics and scale
``/run/error``                 the exception a run ended with
``/log``                       foxglove.Log: Python warnings and errors of shunjun_drake
``/tf``                        foxglove.FrameTransforms: camera in the arm frame (calibration)
``/calibration``               the Calibration in use (15 parameters, std, provenance)
``/camera/depth``              foxglove.RawImage 32FC1 [m]: measured z, NaN where invalid
``/camera/cloud``              foxglove.RawImage 32FC3: x, y, z, only for a camera whose
                               cloud the depth does not rebuild exactly
``/camera/color_registered``   foxglove.RawImage rgb8: colour on the depth grid (0 where the
                               cloud has no point: the detector never sees those)
``/camera/confidence``         foxglove.RawImage mono8 (255 = 1)
``/camera/color``              foxglove.CompressedImage jpeg: the colour camera (viewing only)
``/camera/calibration``        foxglove.CameraCalibration of the depth grid
``/perception/detections``     targets in C and A with covariances, the q and frame used
``/perception/scene``          foxglove.SceneUpdate: the targets in A as spheres
``/strategy/busy``             the planner's busy flag at each look of the selector
``/strategy/decision``         allowed techniques, seen targets, options, chosen, why, and
                               the time stamp of the frame it was chosen from
``/planning/plan``             each plan: trajectory samples, contact time, figures
``/servo/state``               commanded and measured servo angles [rad]
``/servo/status``              ServoStatus: mode, rejected commands, per-servo bus health
``/servo/first_command``       each strike's first servo command on hardware: the servo
                               update that sent it, the plan's start, the angles [rad]
``/match/judgement``           each strike's outcome (the hit monitor or a referee)
=============================  ==========================================================

Other parts add topics by writing to them (``runlog.write("/match/call", t, {...})``).

Why depth as float32 and not a 16-bit PNG: replay must give the detections
again within 0.1 mm, so the log keeps exactly what the detector saw, to the
bit. The detector's fits are not smooth in their input: a 16-bit PNG in
millimetres moves points by up to 0.5 mm, and even a last-bit change of a
few points (the cloud's z divided by the scale error and multiplied back)
moved a ``do`` by 11 mm by flipping a region-growing or subsampling choice.
So /camera/depth holds the camera's measured z (before the per-axis scale),
found per pixel so that ``organized_cloud`` rebuilds x, y and z bit for bit
(images.measured_z). A camera whose cloud is not pinhole back-projection gets
the cloud itself (/camera/cloud). The images on the depth grid are raw: the
chunk's zstd compresses them as well as PNG does (the colour noise is what
takes the room) in a tenth of the time; the colour camera's image, for
viewing only, is a JPEG.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from pydrake.math import RotationMatrix

from shunjun_drake.camera.frames import Intrinsics
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.runlog.images import encode_jpeg, measured_z

ARM_FRAME = "arm"          # A
CAMERA_FRAME = "camera"    # C (optical: x right, y down, z forward)

FRAME_TOPICS = ("/camera/depth", "/camera/color_registered", "/camera/confidence",
                "/camera/color", "/camera/cloud")
KIND_RGBA = {"men": (0.9, 0.1, 0.1, 0.8), "kote": (0.95, 0.85, 0.1, 0.8),
             "do": (0.1, 0.3, 0.95, 0.8), "marker": (0.1, 0.8, 0.2, 0.8)}

_VEC3 = {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3}
_TARGET_C = {"type": "object", "properties": {
    "kind": {"type": "string"}, "position_C": _VEC3,
    "covariance": {"type": "array", "description": "3x3, rows [m^2]"},
    "point_count": {"type": "integer"}, "color_fraction": {"type": "number"},
    "fit_rms_m": {"type": ["number", "null"]}, "radius_m": {"type": ["number", "null"]}}}
_TARGET_A = {"type": "object", "properties": {
    "kind": {"type": "string"}, "position_A": _VEC3,
    "covariance_A": {"type": "array", "description": "3x3, rows [m^2]"}}}

#: JSON schemas of the topics this package writes (Foxglove shows the fields by them).
SCHEMAS = {
    "/run/info": {"title": "shunjun.RunInfo", "type": "object"},
    "/run/setup": {"title": "shunjun.RunSetup", "type": "object"},
    "/run/error": {"title": "shunjun.RunError", "type": "object", "properties": {
        "error": {"type": "string"}, "message": {"type": "string"}}},
    "/calibration": {"title": "shunjun.Calibration", "type": "object"},
    "/perception/detections": {"title": "shunjun.Detections", "type": "object", "properties": {
        "source": {"type": "string"}, "frame_time_s": {"type": ["number", "null"]},
        "q_rad": {"type": ["array", "null"]}, "busy": {"type": "boolean"},
        "targets_C": {"type": "array", "items": _TARGET_C},
        "targets_A": {"type": "array", "items": _TARGET_A}}},
    "/strategy/busy": {"title": "shunjun.Busy", "type": "object", "properties": {
        "busy": {"type": "boolean"}}},
    "/strategy/decision": {"title": "shunjun.Decision", "type": "object", "properties": {
        "time_s": {"type": "number"}, "request_id": {"type": "integer"},
        "allowed": {"type": "array", "items": {"type": "string"}},
        "seen": {"type": "array", "items": {"type": "string"}},
        "options": {"type": "array", "items": {"type": "string"}},
        "technique": {"type": "string"}, "target_kind": {"type": "string"},
        "target_A": _VEC3, "why": {"type": "string"},
        "frame_time_s": {"type": ["number", "null"]},
        "frame_wall_unix_s": {"type": ["number", "null"]}}},
    "/planning/plan": {"title": "shunjun.Plan", "type": "object", "properties": {
        "request_id": {"type": "integer"}, "ok": {"type": "boolean"},
        "message": {"type": "string"}, "technique": {"type": ["string", "null"]},
        "start_time_s": {"type": ["number", "null"]},
        "contact_time_s": {"type": ["number", "null"]},
        "duration_s": {"type": ["number", "null"]}, "figures": {"type": "object"},
        "trajectory": {"type": ["object", "null"]}}},
    "/servo/state": {"title": "shunjun.ServoState", "type": "object", "properties": {
        "commanded_rad": {"type": "array", "items": {"type": "number"}},
        "measured_rad": {"type": "array", "items": {"type": "number"}}}},
    "/servo/status": {"title": "shunjun.ServoStatus", "type": "object", "properties": {
        "mode": {"type": "string"}, "backend": {"type": "string"},
        "rejected_commands": {"type": "integer"}, "last_error": {"type": "string"},
        "transactions": {"type": "integer"}, "retries": {"type": "integer"},
        "failures": {"type": "integer"}, "health": {"type": "array"}}},
    "/servo/first_command": {"title": "shunjun.FirstCommand", "type": "object", "properties": {
        "request_id": {"type": "integer"}, "technique": {"type": ["string", "null"]},
        "time_s": {"type": "number"}, "plan_start_s": {"type": "number"},
        "wall_unix_s": {"type": "number"},
        "commanded_rad": {"type": "array", "items": {"type": "number"}}}},
    "/match/judgement": {"title": "shunjun.Judgement", "type": "object", "properties": {
        "technique": {"type": "string"}, "result": {"type": "string"},
        "valid": {"type": "boolean"}, "message": {"type": "string"}}},
}


# --------------------------------------------------------------------------
# JSON
def to_plain(obj):
    """JSON-ready data: dataclasses and dicts by field, arrays as lists, NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def to_json_bytes(obj) -> bytes:
    return json.dumps(to_plain(obj), allow_nan=False, separators=(",", ":")).encode()


def _vec(v) -> list | None:
    return None if v is None else [float(x) for x in np.asarray(v, float).ravel()]


def _stamp(t: float) -> Timestamp:
    ns = max(0, int(round(t * 1e9)))
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


# --------------------------------------------------------------------------
# Camera frames
def frame_messages(frame, *, depth: Intrinsics | None = None, scale=None,
                   stamp_s: float | None = None, jpeg_quality: int = 85
                   ) -> list[tuple[str, object]]:
    """The image messages of a CameraFrame (see the module docstring), stamped `stamp_s`
    (the log time; default the frame's time).

    /camera/depth holds the measured z that rebuilds the cloud exactly with the depth
    intrinsics `depth` and `scale`; when there is none (or no intrinsics), it holds the
    cloud's z and /camera/cloud the cloud's x, y, z (32FC3), exact but three times as big.
    """
    ts = _stamp(frame.time_s if stamp_s is None else stamp_s)
    cloud = np.asarray(frame.point_cloud_C, np.float32)
    h, w = cloud.shape[:2]
    z = measured_z(cloud, depth, scale) if depth is not None and scale is not None else None
    out = []
    if z is None:
        z = cloud[..., 2]
        xyz = np.ascontiguousarray(cloud[..., :3], dtype="<f4")
        out.append(("/camera/cloud", RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=w,
                                              height=h, encoding="32FC3", step=12 * w,
                                              data=xyz.tobytes())))
    z = np.ascontiguousarray(z, dtype="<f4")
    # The colour of points the cloud has; the others never reach the detector.
    creg = np.where(np.isfinite(cloud[..., 2:3]), frame.color_registered, 0).astype(np.uint8)
    conf = np.clip(np.rint(np.asarray(frame.confidence) * 255), 0, 255).astype(np.uint8)
    return out + [
        ("/camera/depth", RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=w, height=h,
                                   encoding="32FC1", step=4 * w, data=z.tobytes())),
        ("/camera/color_registered", RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=w,
                                              height=h, encoding="rgb8", step=3 * w,
                                              data=creg.tobytes())),
        ("/camera/confidence", RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=w,
                                        height=h, encoding="mono8", step=w,
                                        data=conf.tobytes())),
        ("/camera/color", CompressedImage(timestamp=ts, frame_id=CAMERA_FRAME, format="jpeg",
                                          data=encode_jpeg(frame.color, jpeg_quality))),
    ]


def camera_calibration(t: float, intr) -> CameraCalibration:
    """foxglove.CameraCalibration of pinhole intrinsics (no distortion)."""
    K = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    return CameraCalibration(timestamp=_stamp(t), frame_id=CAMERA_FRAME, width=intr.width,
                             height=intr.height, distortion_model="plumb_bob",
                             D=[0.0] * 5, K=K, R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                             P=K[:3] + [0.0] + K[3:6] + [0.0] + K[6:] + [0.0])


# --------------------------------------------------------------------------
# Perception and calibration
def target_C_plain(t) -> dict:
    return {"kind": t.kind, "position_C": _vec(t.position_C),
            "covariance": np.asarray(t.covariance, float).tolist(),
            "point_count": int(t.point_count), "color_fraction": float(t.color_fraction),
            "centroid_C": _vec(getattr(t, "centroid_C", None)),
            "fit_rms_m": getattr(t, "fit_rms_m", None), "radius_m": getattr(t, "radius_m", None),
            "axis_C": _vec(getattr(t, "axis_C", None))}


def target_A_plain(t) -> dict:
    return {"kind": t.kind, "position_A": _vec(t.position_A),
            "covariance_A": np.asarray(t.covariance_A, float).tolist(),
            "point_count": int(t.point_count)}


def detections(targets_C, targets_A, *, source: str, frame_time_s=None, q=None,
               busy: bool = False) -> dict:
    """/perception/detections: what was found in one frame, in C and (through the
    calibration) in A, with the servo angles the self-removal used."""
    return {"source": source, "frame_time_s": frame_time_s,
            "q_rad": _vec(q), "busy": bool(busy),
            "targets_C": [target_C_plain(t) for t in targets_C],
            "targets_A": [target_A_plain(t) for t in targets_A]}


def scene_update(t: float, targets_A) -> SceneUpdate:
    """foxglove.SceneUpdate: each target in A as a sphere (3 sigma across, at least 4 cm)."""
    entities = []
    for i, target in enumerate(targets_A):
        p = np.asarray(target.position_A, float)
        sigma = math.sqrt(max(float(np.max(np.linalg.eigvalsh(target.covariance_A))), 0.0))
        size = max(0.04, 6 * sigma)
        r, g, b, a = KIND_RGBA.get(target.kind, (0.7, 0.7, 0.7, 0.8))
        pose = Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                    orientation=Quaternion(x=0, y=0, z=0, w=1))
        entities.append(SceneEntity(
            timestamp=_stamp(t), frame_id=ARM_FRAME, id=f"target_{i}",
            spheres=[SpherePrimitive(pose=pose, size=Vector3(x=size, y=size, z=size),
                                     color=Color(r=r, g=g, b=b, a=a))],
            texts=[TextPrimitive(pose=pose, billboard=True, font_size=14, scale_invariant=True,
                                 color=Color(r=1, g=1, b=1, a=1), text=target.kind)]))
    return SceneUpdate(entities=entities)


def camera_transform(t: float, transform) -> FrameTransforms:
    """foxglove.FrameTransforms: the camera frame C in the arm frame A (rotation R^T at the
    camera's optical centre; the per-axis scale S is not a rigid motion and is left out)."""
    q = RotationMatrix(np.asarray(transform.R, float).T).ToQuaternion()
    p = transform.camera_position_A()
    return FrameTransforms(transforms=[FrameTransform(
        timestamp=_stamp(t), parent_frame_id=ARM_FRAME, child_frame_id=CAMERA_FRAME,
        translation=Vector3(x=p[0], y=p[1], z=p[2]),
        rotation=Quaternion(x=q.x(), y=q.y(), z=q.z(), w=q.w()))])


# --------------------------------------------------------------------------
# Strategy, planning, servos, errors
def decision(request, history, seen_kinds, allowed, *, time_s: float,
             frame_time_s: float | None = None, rule: str = "uniform",
             probabilities: dict | None = None) -> dict:
    """/strategy/decision of a StrikeRequest chosen at time_s from `allowed` techniques
    and the kinds seen (in the frame stamped frame_time_s) by `rule` (strategy.StrikeChoice:
    "uniform", "most_likely" with each candidate's `probabilities`, or "operator")."""
    options = [k for k in allowed if TECHNIQUE_TARGET[k] in seen_kinds]
    probabilities = {k: float(v) for k, v in (probabilities or {}).items()}
    if rule == "most_likely":
        odds = ", ".join(f"{k} {v:.3f}" for k, v in probabilities.items())
        why = f"most likely to land among allowed and seen: {odds}"
    elif rule == "operator":
        why = "the operator's debug strike"
    else:
        why = f"random among allowed and seen: {options}"
    return {"time_s": time_s, "request_id": int(request.request_id),
            "allowed": list(allowed), "seen": sorted(seen_kinds), "options": options,
            "technique": request.technique,
            "target_kind": TECHNIQUE_TARGET.get(request.technique, ""),
            "target_A": _vec(request.target_A),
            "rule": rule, "probabilities": probabilities, "why": why,
            "frame_time_s": frame_time_s,
            "history": [[a.technique, a.time_s] for a in history]}


def plan(status, *, sample_dt_s: float = 0.02) -> dict:
    """/planning/plan of a PlannerStatus: the trajectory sampled every sample_dt_s."""
    p = status.plan
    out = {"request_id": int(status.request_id), "ok": bool(status.ok),
           "message": status.message, "start_time_s": status.start_time_s,
           "technique": None, "contact_time_s": None, "duration_s": None, "figures": {},
           "trajectory": None}
    if p is not None:
        times = np.arange(0.0, p.duration_s + 1e-9, sample_dt_s)
        q = np.array([p.trajectory.value(s).ravel() for s in times])
        out.update(technique=p.request.technique, side=p.side, contact_time_s=p.contact_time_s,
                   strike_time_s=p.strike_time_s, duration_s=p.duration_s,
                   figures=dict(p.figures), postures_servo_rad=np.asarray(p.postures_servo),
                   trajectory={"time_s": times, "q_rad": q})
    if status.unreachable is not None:
        u = status.unreachable
        out["unreachable"] = {"reason": u.reason, "message": u.message,
                              "infeasible_constraints": list(u.infeasible_constraints)}
    return out


def servo_status(status) -> dict:
    """/servo/status: the ServoStatus with its bus health summed over the servos."""
    health = [dataclasses.asdict(h) for h in status.health]
    total = {k: sum(h[k] for h in health) for k in
             ("transactions", "retries", "failures", "timeouts", "bad_replies", "port_errors")}
    return {"backend": status.backend, "mode": status.mode,
            "rejected_commands": status.rejected_commands, "last_error": status.last_error,
            "updates": status.updates, "update_duration_s": status.update_duration_s,
            "safe_stop_time_s": status.safe_stop_time_s, **total, "health": health}


def judgement(technique: str, outcome, *, start_s: float) -> dict:
    """/match/judgement of a StrikeOutcome (or None: not struck)."""
    if outcome is None:
        return {"technique": technique, "start_s": start_s, "result": "not_struck",
                "valid": False, "message": ""}
    return {"technique": technique, "start_s": start_s, "result": outcome.result,
            "valid": bool(outcome.valid), "message": outcome.message,
            "first_hit_time_s": outcome.first_hit_time_s}


_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "CRITICAL": 5}


def log_message(record, t: float) -> Log:
    """foxglove.Log of a Python logging record."""
    return Log(timestamp=_stamp(t), level=_LEVELS.get(record.levelname, 0),
               message=record.getMessage(), name=record.name, file=record.pathname or "",
               line=record.lineno or 0)


def foxglove_layout():
    """The Foxglove layout shipped for these topics (a Traversable path in the package)."""
    return importlib.resources.files("shunjun_drake.runlog") / "foxglove_layout.json"
