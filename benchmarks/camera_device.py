"""Device camera benchmark: frames decoded per second through the RealSense camera on a recording.

Renders ``--rendered`` frames of the simulated camera (the shipped
``sim_camera`` scenario: 320x240 depth and registered colour, its ToF noise)
and writes them as a RealSense recording with pyrealsense2's software_device
and recorder (camera/rs_record.py), repeated until it holds ``--frames``
frames (30 Hz time stamps). Then, ``--runs`` times each, in turn:

* ours: the device camera (``CameraSource(!RealSenseCamera {playback: ...})``,
  the code that reads a live camera) in a Simulator, one frame per camera
  period, every frame's cloud evaluated: the pipeline, ``rs.align`` to depth, depth
  in metres, the organized cloud in C and the status, as the station gets them;
* the peer: the raw pyrealsense2 loop on the same file, what a script would
  write for the same arrays: pipeline with real time off (and paused while it
  starts, as ours, so that it gets every frame), ``wait_for_frames``,
  ``rs.align`` to depth, depth and colour to numpy.

Opening the file (and the pipeline's start) is outside the timed loop in
both. The figures are medians over the runs; ``recording_mb_per_minute`` is
the file's size per minute of 30 Hz frames.

    .venv/bin/python benchmarks/camera_device.py [--frames 300] [--rendered 10] [--runs 5]
"""

import argparse
import json
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import pyrealsense2 as rs  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402

from shunjun_drake.camera.config import RealSenseCamera  # noqa: E402
from shunjun_drake.camera.rs_record import RealSenseRecorder  # noqa: E402
from shunjun_drake.camera.sources import CameraSource  # noqa: E402
from shunjun_drake.station.camera import make_camera_scene  # noqa: E402
from shunjun_drake.station.scenario import load_scenario  # noqa: E402

FPS = 30


def make_recording(path: Path, frames: int, rendered: int) -> dict:
    """Render `rendered` frames of sim_camera and write `frames` of them (cycling) to path."""
    scene, camera = make_camera_scene(load_scenario("sim_camera"))
    context = scene.CreateDefaultContext()
    sim = Simulator(scene, context)
    sim.Initialize()
    images = []
    for k in range(rendered):
        sim.AdvanceTo((k + 0.5) / camera.rate_hz)
        images.append(scene.GetOutputPort("camera_frame").Eval(context))
    with RealSenseRecorder(path, depth=camera.depth_intrinsics, fps=FPS,
                           scale=camera.scale) as rec:
        for k in range(frames):
            f = images[k % rendered]
            rec.write(type(f)(k / FPS, f.color, f.color_registered, f.depth_m, f.confidence,
                              f.point_cloud_C))
    d = camera.depth_intrinsics
    return {"width": d.width, "height": d.height}


def run_ours(path: Path, n: int) -> tuple[float, int]:
    """(frames per second, frames) of the device camera in a Simulator over the n frames."""
    camera = CameraSource(RealSenseCamera(playback=str(path)))
    try:
        context = camera.CreateDefaultContext()
        sim = Simulator(camera, context)
        status = camera.GetOutputPort("camera_status")
        cloud = camera.GetOutputPort("point_cloud_C")
        t0 = time.perf_counter()
        sim.Initialize()
        k = 0
        while status.Eval(context).frames < n and k <= 2 * n:
            cloud.Eval(context)
            k += 1
            sim.AdvanceTo(k / FPS)
        cloud.Eval(context)
        wall = time.perf_counter() - t0
        frames = status.Eval(context).frames
    finally:
        camera.close()
    return frames / wall, frames


def run_peer(path: Path, n: int) -> tuple[float, int]:
    """(frames per second, frames) of the raw pyrealsense2 loop over the file's n frames."""
    pipe, cfg = rs.pipeline(), rs.config()
    cfg.enable_device_from_file(str(path), repeat_playback=False)
    profile = cfg.resolve(rs.pipeline_wrapper(pipe))
    playback = profile.get_device().as_playback()
    playback.set_real_time(False)
    playback.pause()  # until both streams have started (camera/realsense.py says why)
    pipe.start(cfg)
    playback.resume()
    align = rs.align(rs.stream.depth)
    frames = 0
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            ok, fs = pipe.try_wait_for_frames(1000)
            if not ok:
                break
            fs = align.process(fs)
            depth = np.asanyarray(fs.get_depth_frame().get_data()).astype(np.float32) * 0.001
            color = np.array(fs.get_color_frame().get_data())
            assert depth.shape[:2] == color.shape[:2]
            frames += 1
        wall = time.perf_counter() - t0
    finally:
        pipe.stop()
    return frames / wall, frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames in the recording")
    ap.add_argument("--rendered", type=int, default=10, help="distinct rendered frames")
    ap.add_argument("--runs", type=int, default=5, help="runs of each reader (median)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.db3"
        size = make_recording(path, args.frames, min(args.rendered, args.frames))
        mb = path.stat().st_size / 1e6
        ours, peer = [], []
        for _ in range(args.runs):
            fps, n_ours = run_ours(path, args.frames)
            ours.append(fps)
            fps, n_peer = run_peer(path, args.frames)
            peer.append(fps)
        print(f"device camera: {statistics.median(ours):.0f} frames/s, raw pyrealsense2 loop: "
              f"{statistics.median(peer):.0f} frames/s ({n_ours} and {n_peer} frames of "
              f"{args.frames}); recording {mb:.1f} MB")
    result = {
        "frames": args.frames, "frames_read": n_ours, "peer_frames_read": n_peer,
        **size, "runs": args.runs,
        "device_camera_fps": round(statistics.median(ours), 1),
        "peer_pyrealsense2_fps": round(statistics.median(peer), 1),
        "ratio_vs_peer": round(statistics.median(ours) / statistics.median(peer), 3),
        "recording_mb_per_minute": round(mb / (args.frames / FPS / 60.0), 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
