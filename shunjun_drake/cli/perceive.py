"""`shunjun perceive ...`: look through the camera, detect the targets, record frames.

    shunjun perceive snapshot [--scenario sim] -o out.png [--html PATH] [--meshcat]
    shunjun perceive record [--scenario sim] -o FOLDER [-n 30]
    shunjun perceive record-realsense [--scenario sim_camera] OUT.db3 [--frames 30] [--force]
    shunjun perceive snapshot --scenario replay --folder FOLDER -o out.png
    shunjun perceive snapshot --scenario real --playback OUT.db3 -o out.png
    shunjun perceive survey [--scenario sim_camera] [-n 3] -o profile.yaml

A scenario with ``camera: !NoCamera {}`` (the shipped `sim`) gets the default
``!SimCamera {}``. The detector removes our own arm with the controller's
robot model at the scenario's initial posture and the configured camera pose.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from pydrake.geometry import Rgba, Sphere, StartMeshcat
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake.atomic import atomic_path
from shunjun_drake.camera.config import SIM_SERIAL, NoCamera, RealSenseCamera, ReplayCamera, SimCamera
from shunjun_drake.camera.recording import FrameRecorder, RecordingWriter
from shunjun_drake.camera.rs_record import RealSenseRecorder, check_recording_path
from shunjun_drake.cli.options import (
    SCENARIO,
    CommaList,
    InputFile,
    InputFolder,
    Number,
    OutputFile,
    OutputFolder,
    add_force,
)
from shunjun_drake.perception import DetectorConfig, detect_targets, load_detector_config
from shunjun_drake.perception.survey import survey_opponent
from shunjun_drake.scene.arm import MARKER_RADIUS_M
from shunjun_drake.scene.opponent import DO_RADIUS_M, KOTE_RADIUS_M, MEN_RADIUS_M
from shunjun_drake.scene.profile import save_profile
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import controller_robot, load_scenario
from shunjun_drake.visualization import frame_scene, save_page

log = logging.getLogger(__name__)

KIND_RGB = {"men": (1.0, 0.2, 0.2), "kote": (1.0, 0.9, 0.1), "do": (0.2, 0.4, 1.0),
            "marker": (0.1, 0.9, 0.3)}
#: Radius of the outline drawn around each kind [m]: the scene's sizes (a kind
#: of the user's own gets OTHER_RADIUS_M).
KIND_RADIUS_M = {"men": MEN_RADIUS_M, "kote": KOTE_RADIUS_M, "do": DO_RADIUS_M,
                 "marker": MARKER_RADIUS_M}
OTHER_RADIUS_M = 0.03
REPLAY_FOLDER = InputFolder("replay folder", "record one with `shunjun perceive record -o FOLDER`")
PLAYBACK = InputFile("RealSense recording", "record one with `shunjun perceive record-realsense FILE`")


def add_subparser(subparsers, name: str = "perceive", help: str = "") -> None:
    p = subparsers.add_parser(name, help=help, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="perceive_command", metavar="ACTION")

    def common(s):
        s.add_argument("--scenario", type=SCENARIO, default="sim",
                       help="scenario: a YAML path or a shipped name (default: sim)")
        camera = s.add_mutually_exclusive_group()
        camera.add_argument("--folder", type=REPLAY_FOLDER,
                            help="replay folder (overrides the scenario's camera)")
        camera.add_argument("--playback", type=PLAYBACK,
                            help="RealSense recording (.db3) played by the device camera "
                                 "(overrides the scenario's camera)")

    s = sub.add_parser("snapshot", help="one frame with the detections drawn on it")
    common(s)
    s.add_argument("--detector", type=InputFile("detector config"), help="DetectorConfig YAML")
    s.add_argument("--kinds", type=CommaList(what="kind"),
                   help="comma-separated kinds to detect (e.g. marker)")
    s.add_argument("-o", "--output", default="snapshot.png", type=OutputFile(),
                   help="PNG to write")
    s.add_argument("--html", metavar="PATH", type=OutputFile(),
                   help="save a Meshcat page (cloud + targets)")
    s.add_argument("--meshcat", action="store_true", help="show the cloud in a live Meshcat")
    s.add_argument("--json", action="store_true", help="print the targets as one JSON line")
    add_force(s)
    s.set_defaults(func=_snapshot)

    r = sub.add_parser("record", help="save camera frames to a replay folder")
    common(r)
    r.add_argument("-o", "--output", required=True, type=OutputFolder(("frame_*.npz",), replace=False),
                   help="folder to write (created; it must not hold frames)")
    r.add_argument("-n", type=Number(int, 1), default=30, help="number of frames")
    r.set_defaults(func=_record)

    rr = sub.add_parser("record-realsense",
                        help="save camera frames as a RealSense recording (.db3, pyrealsense2)")
    common(rr)
    rr.add_argument("output", type=OutputFile(), help="recording to write (must end in .db3)")
    rr.add_argument("--frames", "-n", type=Number(int, 1), default=30, help="number of frames")
    add_force(rr, "the recording")
    rr.set_defaults(func=_record_realsense)
    v = sub.add_parser("survey", help="fuse a few frames into the opponent's profile (YAML)")
    common(v)
    v.add_argument("-n", type=Number(int, 1, 100), default=3, help="frames to fuse")
    v.add_argument("-o", "--output", default="opponent_profile.yaml", type=OutputFile(),
                   help="profile YAML to write")
    add_force(v)
    v.set_defaults(func=_survey)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


# --------------------------------------------------------------------------
def load_camera_scenario(path: str, folder: str | None = None, playback: str | None = None):
    """The scenario with a camera: SimCamera when it has none; ReplayCamera(folder) or the
    RealSense camera playing `playback` if given."""
    scenario = load_scenario(path)
    if folder:
        scenario.camera = ReplayCamera(folder=str(folder))
    elif playback:
        base = scenario.camera if isinstance(scenario.camera, RealSenseCamera) else (
            RealSenseCamera())
        scenario.camera = dataclasses.replace(base, playback=str(playback))
    elif isinstance(scenario.camera, NoCamera):
        scenario.camera = SimCamera()
    return scenario


def _detector_config(args):
    cfg = load_detector_config(args.detector) if args.detector else DetectorConfig()
    if args.kinds:
        cfg.kinds = args.kinds
        cfg.validate("--kinds")
    return cfg


def take_snapshot(scenario, config=None):
    """(frame, targets, X_WC, colour intrinsics) of the scenario's camera at t = 0 (the
    first replayed or device frame)."""
    diagram, camera = make_camera_scene(scenario)
    try:
        context = diagram.CreateDefaultContext()
        Simulator(diagram, context).Initialize()
        frame = diagram.GetOutputPort("camera_frame").Eval(context)
        X_WC = diagram.GetOutputPort("X_WC").Eval(context)
    finally:
        camera.close()
    targets = detect_targets(frame.point_cloud_C, config, robot=controller_robot(scenario),
                             q=scenario.initial_position_rad, X_AC=scenario.camera_pose.X_AC())
    return frame, targets, X_WC, camera.color_intrinsics


def draw_snapshot(frame, targets, path, *, color_intrinsics, title: str = "") -> Path:
    """PNG of the colour image with each target's centre and outline projected on it."""
    K = color_intrinsics
    fig = Figure(figsize=(13, 5))
    axes = fig.subplots(1, 2)
    axes[0].imshow(frame.color)
    for t in targets:
        x, y, z = t.position_C
        if z <= 0:
            continue
        u, v = K.fx * x / z + K.cx, K.fy * y / z + K.cy
        radius_m = KIND_RADIUS_M.get(t.kind, OTHER_RADIUS_M)
        col = KIND_RGB.get(t.kind, (1, 1, 1))
        axes[0].add_patch(Circle((u, v), K.fx * radius_m / z, fill=False, lw=2, color=col))
        axes[0].plot(u, v, "+", color=col, ms=12, mew=2)
        axes[0].text(u + 6, v - 6, f"{t.kind} {1e3 * z:.0f} mm", color=col, fontsize=9,
                     bbox=dict(facecolor="black", alpha=0.5, lw=0))
    axes[0].set_title(title or f"{len(targets)} targets")
    axes[1].imshow(frame.confidence, cmap="viridis", vmin=0, vmax=1)
    axes[1].set_title("ToF confidence")
    for a in axes:
        a.set_axis_off()
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    return path


def show_in_meshcat(meshcat, frame, targets, X_WC, *, prefix: str = "perception") -> None:
    """The cloud (in C, placed at X_WC) and a sphere per target."""
    cloud = frame.point_cloud_C.reshape(-1, 6)
    ok = np.isfinite(cloud[:, :3]).all(axis=1)
    pc = PointCloud(int(ok.sum()), Fields(BaseField.kXYZs | BaseField.kRGBs))
    pc.mutable_xyzs()[:] = cloud[ok, :3].T
    pc.mutable_rgbs()[:] = np.clip(cloud[ok, 3:], 0, 255).astype(np.uint8).T
    meshcat.SetObject(f"{prefix}/cloud", pc, point_size=0.003)
    meshcat.SetTransform(prefix, X_WC)
    for i, t in enumerate(targets):
        path = f"{prefix}/targets/{i}_{t.kind}"
        meshcat.SetObject(path, Sphere(0.012), Rgba(*KIND_RGB.get(t.kind, (1, 1, 1)), 0.9))
        meshcat.SetTransform(path, RigidTransform(np.asarray(t.position_C, float)))


def _snapshot(args) -> int:
    scenario = load_camera_scenario(args.scenario, args.folder, args.playback)
    cfg = _detector_config(args)
    frame, targets, X_WC, K = take_snapshot(scenario, cfg)
    out = draw_snapshot(frame, targets, args.output, color_intrinsics=K,
                        title=f"{args.scenario}: " + ", ".join(t.kind for t in targets))
    for t in targets:
        print(f"{t.kind:6s} position_C [mm] {np.round(1e3 * t.position_C, 1)}  "
              f"points {t.point_count}  colour {t.color_fraction:.0%}  fit rms "
              f"{1e3 * t.fit_rms_m:.1f} mm")
    print(f"wrote {out}")
    if args.html or args.meshcat:
        meshcat = StartMeshcat()
        show_in_meshcat(meshcat, frame, targets, X_WC)
        frame_scene(meshcat, opponent=scenario.opponent)
        if args.html:
            save_page(meshcat, args.html)
            print(f"wrote {args.html}")
        if args.meshcat:
            input(f"Meshcat at {meshcat.web_url()}; press Enter to quit ")
    if args.json:
        print(json.dumps({"targets": [{"kind": t.kind, "position_C": [float(v) for v in
                                                                     t.position_C],
                                       "point_count": t.point_count} for t in targets]}))
    return 0


def survey_frames(scenario, n: int) -> list:
    """n frames of the scenario's camera (the simulated one: n noise seeds), our arm at its
    initial posture."""
    clouds = []
    for k in range(n):
        sc = dataclasses.replace(scenario, random_seed=(scenario.random_seed + k) % 2**32)
        diagram, _ = make_camera_scene(sc)
        context = diagram.CreateDefaultContext()
        Simulator(diagram, context).Initialize()
        clouds.append(np.array(diagram.GetOutputPort("camera_frame").Eval(context).point_cloud_C))
        if isinstance(scenario.camera, ReplayCamera):
            break  # a replay's first frame: the same each time
    return clouds


def _survey(args) -> int:
    scenario = load_camera_scenario(args.scenario, args.folder)
    profile = survey_opponent(survey_frames(scenario, args.n), robot=controller_robot(scenario),
                              q=scenario.initial_position_rad,
                              X_AC=scenario.camera_pose.X_AC())
    for kind, t in profile.targets.items():
        print(f"{kind:5s} {t.shape:8s} radius {1e3 * t.radius_m:5.1f} mm  length "
              f"{1e3 * t.length_m:5.1f} mm  seen in {t.frames}/{profile.frames} frames")
    print(f"obstacles: {len(profile.obstacles)} boxes")
    out = save_profile(profile, args.output)
    print(f"wrote {out}")
    print(json.dumps({"profile": str(out), "frames": profile.frames,
                      "targets": {k: {"shape": t.shape, "radius_m": round(t.radius_m, 4),
                                      "length_m": round(t.length_m, 4)}
                                  for k, t in profile.targets.items()},
                      "obstacles": len(profile.obstacles)}))
    return 0


def record_frames(scenario, folder, n: int) -> int:
    """Simulate the scenario's camera for n frames and save them; returns frames written."""
    scene, camera = make_camera_scene(scenario)
    builder = DiagramBuilder()
    builder.AddSystem(scene)
    writer = RecordingWriter(folder, depth=camera.depth_intrinsics, color=camera.color_intrinsics,
                             rate_hz=camera.rate_hz, scale=camera.scale,
                             source=f"shunjun perceive record ({type(scenario.camera).__name__})")
    rec = builder.AddSystem(FrameRecorder(writer, rate_hz=camera.rate_hz, max_frames=n))
    builder.Connect(scene.GetOutputPort("camera_frame"), rec.get_input_port(0))
    diagram = builder.Build()
    sim = Simulator(diagram)
    # Frames at k / rate for k = 0..n-1; the recorder samples each half a
    # period later.
    sim.AdvanceTo((n - 0.5) / camera.rate_hz + 1e-6)
    return rec.count


def _record(args) -> int:
    scenario = load_camera_scenario(args.scenario, args.folder, args.playback)
    count = record_frames(scenario, args.output, args.n)
    print(f"wrote {count} frames to {args.output}")
    return 0


def record_realsense(scenario, path, n: int, *, skip=()) -> int:
    """The scenario's camera for n frames, written as a RealSense recording (camera/rs_record.py).

    Frame k is the camera's frame at k / rate; the frame numbers of the frames
    whose index is in `skip` are left out before them (as frames a camera
    dropped). Returns the frames written.
    """
    check_recording_path(path)
    scene, camera = make_camera_scene(scenario)
    try:
        context = scene.CreateDefaultContext()
        sim = Simulator(scene, context)
        sim.Initialize()
        port = scene.GetOutputPort("camera_frame")
        with RealSenseRecorder(path, depth=camera.depth_intrinsics,
                               fps=max(1, round(camera.rate_hz)), scale=camera.scale,
                               serial=camera.serial or SIM_SERIAL) as rec:
            for k in range(n):
                # Half a period after the update at k / rate (Drake runs an update due at
                # the end of an advance at the start of the next one).
                sim.AdvanceTo((k + 0.5) / camera.rate_hz)
                rec.write(port.Eval(context), skip=int(k in skip))
            return rec.count
    finally:
        camera.close()


def _record_realsense(args) -> int:
    scenario = load_camera_scenario(args.scenario, args.folder, args.playback)
    count = record_realsense(scenario, args.output, args.frames)
    print(f"wrote {count} frames to {args.output}")
    return 0

