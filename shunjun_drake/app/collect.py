"""Collect calibration samples by driving the station (simulation or real) through poses.

For each pose: command it on the station's ``position`` input, advance until
``position_measured`` has settled, measure the marker on the shinai tip in
the camera frame, gate the measurement against the current model's
prediction, and append the sample (fsync'd) to the samples file. The model
used for gating is refined by a quick calibration solve as samples arrive.

The simulated station runs as fast as it computes. The real one (IcsServos)
runs under a real-time Simulator, as `shunjun run` drives it: the ICS
interface talks to the bus once a period, so the settle timeout and the wait
for a camera frame are wall-clock seconds there, and a safe stop of the
servos ends the collection (the samples so far are kept; `--resume`).

Marker measurement, in order of preference:

* the station's camera: an output port whose name contains ``point_cloud``;
  perception's organized (H, W, 6) cloud goes through the TargetDetector's
  marker kind (region growing, HSV rule, sphere fit on the visible cap); a
  Drake PointCloud falls back to the green points' centroid pushed back by
  half the sphere's radius along the viewing ray;
* in simulation without a camera: the marker's true position from the plant,
  mapped into C with the scenario's camera pose and scale, plus Gaussian
  noise -- so collection and calibration can run before perception exists.
  The real station has no such truth: without a camera it refuses
  (ConfigError) before the servos are touched.

A device camera that is stale when the marker is measured skips the pose; one
that is lost ends the collection (CalibrationError; the samples are kept).
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from shunjun_drake import scene
from shunjun_drake.calibration.model import ModelParameters, predict
from shunjun_drake.calibration.poses import Workspace, generate_poses
from shunjun_drake.calibration.samples import CalibrationSample, SamplesHeader, SamplesWriter
from shunjun_drake.calibration.solver import SolveOptions, solve_calibration
from shunjun_drake.camera.config import SimCamera
from shunjun_drake.errors import CalibrationError, ConfigError
from shunjun_drake.perception import DetectorConfig, detect_targets
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.runlog.record import log_station_frame
from shunjun_drake.scene.arm import MARKER_RADIUS_M
from shunjun_drake.scene.parts import MARKER_GREEN
from shunjun_drake.station.builder import Station, make_station
from shunjun_drake.station.scenario import load_scenario

log = logging.getLogger(__name__)

MARKER_RGB = np.array(MARKER_GREEN[:3])  # the marker sphere's colour (scene.parts)


@dataclass
class CollectOptions:
    """How to wait for the arm and judge a marker measurement."""

    settle_tolerance_rad: float = 0.02    # |q_measured - q_commanded| per joint (gravity droop)
    settle_speed_rad_s: float = 0.02      # and joint speeds below this
    settle_timeout_s: float = 4.0         # per pose (simulated or real time)
    step_s: float = 0.05                  # simulator advance per check
    initial_gate_m: float = 0.30          # gate before the model is refined [m]
    min_gate_m: float = 0.03              # gate floor once calibrated [m]
    refine_every: int = 10                # re-solve the gating model every this many samples
    oracle_noise_m: float = 0.002         # simulated marker noise without a camera [m]
    # A simulated camera renders at most this often while collecting [Hz]: the
    # arm is still when the marker is measured, so a frame per pose is enough,
    # and rendering at 30 Hz through every move dominates the run time.
    sim_camera_rate_hz: float = 5.0


def _cloud_port(station):
    for i in range(station.num_output_ports()):
        port = station.get_output_port(i)
        if "point_cloud" in port.get_name():
            return port
    return None


def marker_from_cloud(cloud, *, rgb=MARKER_RGB, tolerance=0.25, min_points=5) -> np.ndarray | None:
    """The marker centre in the cloud's frame from its green points, or None."""
    xyz = np.asarray(cloud.xyzs()).T
    colours = np.asarray(cloud.rgbs()).T / 255.0 if cloud.has_rgbs() else None
    if colours is None:
        return None
    ok = np.isfinite(xyz).all(axis=1) & (np.linalg.norm(colours - rgb, axis=1) < tolerance)
    if ok.sum() < min_points:
        return None
    c = xyz[ok].mean(axis=0)
    return c + 0.5 * MARKER_RADIUS_M * c / np.linalg.norm(c)


def marker_from_detector(cloud: np.ndarray) -> np.ndarray | None:
    """The marker centre in C by perception's detector (green sphere fit), or None.

    The robot is not removed from the cloud here: the marker sits on the shinai.
    The detection with most points wins when there are several.
    """
    found = [t for t in detect_targets(cloud, DetectorConfig(kinds=["marker"]))
             if t.kind == "marker"]
    if not found:
        return None
    best = max(found, key=lambda t: t.point_count)
    return np.asarray(best.position_C, float)


class _StationRig:
    """The station under a Simulator (real time on hardware), with the ports collection needs.

    Nothing moves until :meth:`start`.

    Raises:
        ConfigError: on hardware without a camera.
    """

    def __init__(self, station: Station):
        self.station = station
        scenario = station.scenario
        self.cloud = _cloud_port(station)
        if station.hardware and self.cloud is None:
            raise ConfigError(
                "calibration on the real servos measures the marker with the camera, and the "
                "scenario has `camera: !NoCamera {}` (the marker's true position is known "
                "only in simulation); configure the camera (or !ReplayCamera {folder: ...})")
        self.simulator = Simulator(station)
        if station.hardware:
            self.simulator.set_target_realtime_rate(1.0)
        self.context = self.simulator.get_mutable_context()
        self.position = station.GetInputPort("position")
        self.measured = station.GetOutputPort("position_measured")
        self.estimated = station.GetOutputPort("state_estimated")
        self.status = station.GetOutputPort("status")
        self.frame_period_s = (1.0 / station.GetSubsystemByName("camera").rate_hz
                               if self.cloud is not None else 0.0)
        self.camera_status = (station.GetOutputPort("camera_status")
                              if station.HasOutputPort("camera_status") else None)
        self.scale_C = np.asarray(scenario.camera_pose.scale, float)
        self.rng = np.random.default_rng(scenario.random_seed)

    def start(self) -> None:
        """Hold the scenario's initial posture (on hardware: open the bus, soft start)."""
        self.position.FixValue(self.context,
                               np.asarray(self.station.scenario.initial_position_rad, float))
        self.simulator.Initialize()

    def _advance(self, dt: float) -> None:
        self.simulator.AdvanceTo(self.context.get_time() + dt)
        if self.station.hardware:
            status = self.status.Eval(self.context)
            if status.mode.startswith("safe_stop"):
                raise CalibrationError(f"the servos stopped ({status.mode}): "
                                       f"{status.last_error}; the samples so far are kept")

    def move_to(self, q: np.ndarray, opts: CollectOptions) -> tuple[np.ndarray, bool]:
        # Real time from here: the wall time spent measuring and solving since the
        # last move is not made up in a burst of bus updates.
        self.simulator.ResetStatistics()
        self.position.FixValue(self.context, q)
        t_end = self.context.get_time() + opts.settle_timeout_s
        while self.context.get_time() < t_end:
            self._advance(opts.step_s)
            qm = np.array(self.measured.Eval(self.context))
            v = np.array(self.estimated.Eval(self.context))[NUM_JOINTS:]
            if (np.abs(qm - q).max() < opts.settle_tolerance_rad
                    and np.abs(v).max() < opts.settle_speed_rad_s):
                return qm, True
        return np.array(self.measured.Eval(self.context)), False

    def measure_marker(self, opts: CollectOptions) -> np.ndarray | None:
        if self.cloud is not None:
            # A frame taken after the arm settled: wait for the next camera update.
            self._advance(self.frame_period_s + 1e-3)
            if self.camera_status is not None:  # a device camera: no old picture
                status = self.camera_status.Eval(self.context)
                if status.state == "lost":
                    raise CalibrationError(f"{status.describe()}; the samples so far are kept "
                                           f"(`--resume` once it is back)")
                if not status.ok:
                    return None
            cloud = self.cloud.Eval(self.context)
            log_station_frame(self.station, self.context, source="collect",
                              config=DetectorConfig(kinds=["marker"]))
            if isinstance(cloud, np.ndarray):  # perception's organized (H, W, 6) cloud in C
                return marker_from_detector(cloud)
            return marker_from_cloud(cloud)
        # Simulation only (the rig refuses hardware without a camera): the truth.
        plant = self.station.plant()
        X_WB = plant.EvalBodyPoseInWorld(self.station.plant_context(self.context),
                                         plant.GetBodyByName("shinai", self.station.models.arm))
        # The marker sphere sits at the shinai tip, (0, 0, L4) in the shinai body.
        p_W = X_WB.multiply(np.array([0.0, 0.0, self.station.plant_robot.wrist_to_tip_m]))
        p_C = self.station.models.X_WC.inverse().multiply(p_W)
        return self.scale_C * p_C + self.rng.normal(scale=opts.oracle_noise_m, size=3)

    def close(self) -> None:
        self.station.close()


def initial_model(robot: RobotParams, scenario) -> ModelParameters:
    """The ruler model with the camera's nominal mounting pose (for poses and gating)."""
    X_CA = scenario.camera_pose.X_AC().inverse()
    return ModelParameters.from_robot(robot, SR=X_CA.rotation().matrix(),
                                      t_m=X_CA.translation())


def collect_samples(scenario_path: str, output: str, *, n: int = 50, resume: bool = False,
                    seed: int = 0, options: CollectOptions | None = None,
                    progress: Callable[[int, int, str], None] | None = None,
                    scenario=None, overwrite: bool = False) -> list[CalibrationSample]:
    """Drive the station through n generated poses and record samples to `output`.

    Each sample records its pose's index, so `resume` continues after the last pose
    tried (skipped poses are not tried again) with the poses of the same `n` and
    `seed`. An existing `output` is continued with `resume`, replaced with
    `overwrite`, else refused. Returns every sample in the file (including resumed ones).

    Raises:
        CalibrationError: when the arm does not settle or the marker is not
            seen on too many poses, or the file to resume holds other poses.
        ConfigError: n < 1, or `output` exists without `resume` or `overwrite`.
    """
    if n < 1:
        raise ConfigError(f"n = {n}: collect at least one pose")
    opts = options or CollectOptions()
    scenario = copy.deepcopy(scenario) if scenario is not None else load_scenario(scenario_path)
    scenario.calibration_marker = True
    if isinstance(scenario.camera, SimCamera):
        scenario.camera.rate_hz = min(scenario.camera.rate_hz, opts.sim_camera_rate_hz)
    rig = _StationRig(make_station(scenario))
    robot = rig.station.controller_robot
    model = initial_model(robot, scenario)
    # Keep clear of the opponent: its front is about distance_m - 0.1 m ahead of the stand.
    front_A = scenario.opponent.distance_m - 0.10 - float(scene.P_W_SHOULDER[0])
    poses = generate_poses(n, robot=robot, params=model, rng=np.random.default_rng(seed),
                           workspace=Workspace(max_forward_m=front_A)).q
    header = SamplesHeader(robot=robot.name, camera=type(scenario.camera).__name__,
                           camera_serial=rig.station.camera_serial(),
                           note=f"scenario {scenario_path}; seed {seed}")
    report = progress or (lambda i, k, msg: log.info("[%d/%d] %s", i, k, msg))
    x_model = model.to_vector()
    gate = opts.initial_gate_m
    if overwrite and not resume:
        Path(output).unlink(missing_ok=True)
    with SamplesWriter(output, header, resume=resume) as writer:
        start = resume_index(writer.existing, poses, output)
        rejected = start - len(writer.existing)  # poses tried before and skipped
        if writer.existing:
            report(start, n, f"resuming at pose {start} after {len(writer.existing)} samples")
            x_model, gate = _refine(writer.existing, robot, x_model, gate, opts)
        try:
            if start < n:
                rig.start()
            for i in range(start, n):
                q = poses[i]
                robot.check_command(q, f"calibration pose {i}")
                q_meas, settled = rig.move_to(q, opts)
                if not settled:  # blocked on the way? go via the home posture once
                    rig.move_to(np.asarray(scenario.initial_position_rad, float), opts)
                    q_meas, settled = rig.move_to(q, opts)
                if not settled:
                    report(i + 1, n, f"pose {i} did not settle (error "
                           f"{np.abs(q_meas - q).max():.4f} rad); skipped")
                    rejected += 1
                    continue
                marker = rig.measure_marker(opts)
                if marker is None:
                    report(i + 1, n, f"pose {i}: marker not seen; skipped")
                    rejected += 1
                    continue
                predicted = predict(x_model, q_meas)[0]
                err = float(np.linalg.norm(marker - predicted))
                if err > gate:
                    report(i + 1, n, f"pose {i}: marker {err * 1e3:.0f} mm from the prediction "
                           f"(gate {gate * 1e3:.0f} mm); skipped")
                    rejected += 1
                    continue
                writer.append(CalibrationSample(q_commanded=q.tolist(), q_measured=q_meas.tolist(),
                                                marker_C=marker.tolist(), confidence=1.0,
                                                time_s=float(rig.context.get_time()),
                                                pose_index=i))
                k = len(writer.existing)
                report(i + 1, n, f"sample {k}: marker {np.round(marker, 4).tolist()} m, "
                       f"{err * 1e3:.1f} mm from the model")
                if k >= 12 and k % opts.refine_every == 0:
                    x_model, gate = _refine(writer.existing, robot, x_model, gate, opts)
        finally:
            rig.close()
        samples = list(writer.existing)
    if rejected > n // 2:
        raise CalibrationError(f"{rejected} of {n} poses gave no usable sample; check the "
                               f"camera sees the marker (scenario calibration_marker) and the "
                               f"servos settle")
    return samples


def resume_index(samples: list[CalibrationSample], poses: np.ndarray, path) -> int:
    """The pose to continue at: one after the last pose the samples were taken at.

    A sample written before samples carried their pose index is found by its
    commanded angles among `poses`.

    Raises:
        CalibrationError: a sample was not taken at these poses (another n, seed,
            robot or scenario), or out of order.
    """
    last = -1
    for k, s in enumerate(samples):
        i = s.pose_index
        if i is None:
            found = np.flatnonzero(np.abs(poses - np.asarray(s.q_commanded, float)).max(axis=1)
                                   < 1e-9)
            i = int(found[0]) if len(found) else None
        if (i is None or not last < i < len(poses)
                or np.abs(poses[i] - np.asarray(s.q_commanded, float)).max() >= 1e-9):
            raise CalibrationError(
                f"{path}: sample {k + 1} was not taken at one of these {len(poses)} poses "
                f"(pose index {s.pose_index}); resume with the scenario, -n and --seed it was "
                f"collected with, or start a new file")
        last = i
    return last + 1


def _refine(samples, robot, x_model, gate, opts):
    """A quick calibration of what is recorded so far, to tighten the gate."""
    if len(samples) < 12:
        return x_model, gate
    try:
        res = solve_calibration(samples, robot=robot,
                                options=SolveOptions(robust="cauchy", holdout_folds=0,
                                                     require_observable=False))
    except CalibrationError as e:
        log.info("gating model not refined yet: %s", e)
        return x_model, gate
    return res.x, max(opts.min_gate_m, 6.0 * res.rms_residual_m)
