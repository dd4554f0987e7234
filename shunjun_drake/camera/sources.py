"""CameraSource: the RGB-D camera, simulated (Drake's renderer), replayed, or a device.

Backends (``scenario.camera``, camera/config.py):

* ``!SimCamera {...}`` renders the scene with two Drake ``RgbdSensor``s on the
  camera's optical frame C (one for depth and the colour registered to it at
  the depth intrinsics, one for the 640x480 colour camera) and applies a ToF
  noise model (camera/tof.py).
* ``!MirrorCamera {...}`` is the same on the real station (hardware in the
  loop): the scene it renders is the mirror plant the servos' replies move;
  ``stop_after_s`` stops its frames (a camera fault, for tests).
* ``!ReplayCamera {folder: ...}`` plays back frames recorded with
  ``FrameRecorder`` / ``RecordingWriter`` (camera/recording.py has the folder
  format), from any backend, including a real camera whose driver writes the
  same files.
* ``!RealSenseCamera {...}`` reads an Intel RealSense camera, or plays a
  RealSense recording through the same code (camera/device.py,
  camera/realsense.py); it adds the ``camera_status`` port (CameraStatus).

Ports (the same for every backend; all sampled at the camera rate, held in
state, so no output depends directly on an input):

* ``color_image`` -- ImageRgba8U, colour camera (640x480).
* ``depth_image`` -- ImageDepth32F [m] on the depth grid (320x240): the
  measured z (scale error and noise included); NaN where there is no return.
* ``confidence_image`` -- ImageGrey8U, 0..255 = confidence 0..1.
* ``point_cloud_C`` -- AbstractValue of a float32 numpy array (240, 320, 6),
  organized like the depth image: x, y, z [m] in C (x right, y down, z out of
  the lens), then r, g, b in 0..255 from the registered colour. Points whose
  confidence is below ``min_confidence`` or with no return are NaN in x, y, z.
* ``camera_frame`` -- AbstractValue of :class:`CameraFrame` (all of the above
  plus the time stamp), for recorders and viewers.
"""

import logging
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U, RgbdSensor

from shunjun_drake.camera.config import SIM_SERIAL, RealSenseCamera, ReplayCamera, SimCamera
from shunjun_drake.camera.device import DeviceCamera
from shunjun_drake.camera.frames import CameraFrame, color_intrinsics, depth_intrinsics
from shunjun_drake.camera.framesource import CAMERA_PORTS, FrameSource
from shunjun_drake.camera.realsense import RealSenseBackend
from shunjun_drake.camera.recording import Recording, load_recording
from shunjun_drake.camera.tof import tof_measurement
from shunjun_drake.errors import ConfigError

log = logging.getLogger(__name__)

RENDERER_NAME = "shunjun_vtk"
#: The device cameras' configs and the backends that open them (camera/device.py).
DEVICE_BACKENDS = {RealSenseCamera: RealSenseBackend}


class SimToFCamera(FrameSource):
    """The ToF noise model on rendered images, sampled at the camera rate.

    .. pydrake_system::

        name: SimToFCamera
        input_ports:
        - depth_true
        - color_registered_true
        - color_true
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    Each frame's noise comes from ``np.random.default_rng([random_seed, k])``
    with k the frame number (round(t * rate)), so a frame is reproducible
    from the seed and its time alone. A MirrorCamera with ``stop_after_s``
    stops delivering then: the last frame is held with its time stamp.
    """

    def __init__(self, cfg: SimCamera, *, scale=(1.0, 1.0, 1.0), random_seed: int = 0):
        cfg.validate()
        super().__init__(depth=depth_intrinsics(cfg), color=color_intrinsics(cfg),
                         rate_hz=cfg.rate_hz)
        self._cfg, self._scale, self._seed = cfg, np.asarray(scale, float), int(random_seed)
        d, c = self._depth, self._color
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_true", AbstractValue.Make(ImageDepth32F(d.width, d.height)))
        self._creg_port = self.DeclareAbstractInputPort(
            "color_registered_true", AbstractValue.Make(ImageRgba8U(d.width, d.height)))
        self._color_port = self.DeclareAbstractInputPort(
            "color_true", AbstractValue.Make(ImageRgba8U(c.width, c.height)))

    def _update(self, context, state):
        stop = getattr(self._cfg, "stop_after_s", 0.0)
        if stop > 0 and context.get_time() >= stop:
            return EventStatus.DidNothing()     # the injected fault: no new frame
        return super()._update(context, state)

    def _make_frame(self, context) -> CameraFrame:
        t = context.get_time()
        k = int(round(t * self._cfg.rate_hz))
        rng = np.random.default_rng([self._seed, k])
        depth = self._depth_port.Eval(context).data[..., 0]
        creg = self._creg_port.Eval(context).data[..., :3]
        color = self._color_port.Eval(context).data[..., :3]
        depth_m, conf, cloud, creg_noisy = tof_measurement(depth, creg, self._depth, self._cfg,
                                                           self._scale, rng)
        if self._cfg.color_noise_std > 0:
            noisy = color.astype(np.float32) + self._cfg.color_noise_std * rng.standard_normal(
                color.shape, dtype=np.float32)
            color = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return CameraFrame(t, np.array(color, np.uint8), creg_noisy, depth_m, conf, cloud)


class ReplayFrames(FrameSource):
    """Frames from a recording folder, by time stamp (camera/recording.py: the format).

    .. pydrake_system::

        name: ReplayFrames
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame

    At diagram time t the frame shown is the last one whose time stamp,
    relative to the first frame's, is <= t (modulo the recording's length
    when ``loop``). The recording is read and checked when constructed.
    """

    def __init__(self, cfg: ReplayCamera):
        rec = load_recording(cfg.folder)
        super().__init__(depth=rec.depth_intrinsics, color=rec.color_intrinsics,
                         rate_hz=rec.rate_hz)
        self._rec, self._loop = rec, cfg.loop
        self.scale = rec.scale

    @property
    def recording(self) -> Recording:
        return self._rec

    def _make_frame(self, context) -> CameraFrame:
        t = context.get_time()
        times = self._rec.times_s - self._rec.times_s[0]
        length = times[-1] + 1.0 / self._rec.rate_hz
        if self._loop and t >= length:
            t = math.fmod(t, length)
        i = int(np.searchsorted(times, t + 1e-9, side="right")) - 1
        f = self._rec.frames[max(i, 0)]
        return CameraFrame(context.get_time(), f.color, f.color_registered, f.depth_m,
                           f.confidence, f.point_cloud_C)


# --------------------------------------------------------------------------
# The sim camera's renderer
def _render_cameras(cfg: SimCamera):
    d, c = depth_intrinsics(cfg), color_intrinsics(cfg)
    clip = ClippingRange(0.01, 10.0)
    core_d = RenderCameraCore(RENDERER_NAME, d.camera_info(), clip, RigidTransform())
    core_c = RenderCameraCore(RENDERER_NAME, c.camera_info(), clip, RigidTransform())
    depth_cam = DepthRenderCamera(core_d, DepthRange(0.02, 2.0 * cfg.max_depth_m + 0.1))
    return ColorRenderCamera(core_d, False), depth_cam, ColorRenderCamera(core_c, False)


def ensure_renderer(scene_graph, light_intensity: float = 1.0) -> None:
    """Give the scene graph our VTK renderer (once): Drake's headlight, scaled by
    `light_intensity` (1: Drake's default light)."""
    if not scene_graph.HasRenderer(RENDERER_NAME):
        params = RenderEngineVtkParams()
        if light_intensity != 1.0:
            params.lights = [LightParameter(intensity=light_intensity)]
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(params))


class CameraSource(Diagram):
    """The scenario's camera: a SimCamera (rendered + ToF model), a ReplayCamera or a device.

    .. pydrake_system::

        name: CameraSource
        input_ports:
        - query_object (SimCamera only)
        output_ports:
        - color_image
        - depth_image
        - confidence_image
        - point_cloud_C
        - camera_frame
        - camera_status (devices only)

    Args:
        config: SimCamera, ReplayCamera or RealSenseCamera.
        scene_graph: the SceneGraph to render (SimCamera; gets a VTK renderer).
        X_WC: the camera's optical frame in the world (SimCamera).
        scale: the per-axis scale error of measured points (SimCamera).
        random_seed: seed of the noise (SimCamera).
    """

    def __init__(self, config: SimCamera | ReplayCamera | RealSenseCamera, *, scene_graph=None,
                 X_WC: RigidTransform | None = None, scale=(1.0, 1.0, 1.0),
                 random_seed: int = 0):
        super().__init__()
        builder = DiagramBuilder()
        if isinstance(config, SimCamera):
            if scene_graph is None or X_WC is None:
                raise ConfigError("CameraSource(SimCamera) needs the scene_graph and X_WC")
            ensure_renderer(scene_graph, config.light_intensity)
            creg_cam, depth_cam, color_cam = _render_cameras(config)
            world = scene_graph.world_frame_id()
            depth_sensor = builder.AddNamedSystem(
                "depth_sensor", RgbdSensor(world, X_WC, creg_cam, depth_cam))
            color_sensor = builder.AddNamedSystem(
                "color_sensor", RgbdSensor(world, X_WC, color_cam, depth_cam))
            tof = builder.AddNamedSystem("tof", SimToFCamera(config, scale=scale,
                                                             random_seed=random_seed))
            builder.ExportInput(depth_sensor.query_object_input_port(), "query_object")
            builder.ConnectInput("query_object", color_sensor.query_object_input_port())
            builder.Connect(depth_sensor.depth_image_32F_output_port(),
                            tof.GetInputPort("depth_true"))
            builder.Connect(depth_sensor.color_image_output_port(),
                            tof.GetInputPort("color_registered_true"))
            builder.Connect(color_sensor.color_image_output_port(),
                            tof.GetInputPort("color_true"))
            source = tof
        elif isinstance(config, ReplayCamera):
            source = builder.AddNamedSystem("replay", ReplayFrames(config))
        elif type(config) in DEVICE_BACKENDS:
            source = builder.AddNamedSystem("device", DeviceCamera(
                DEVICE_BACKENDS[type(config)](config), stale_after_s=config.stale_after_s,
                lost_after_s=config.lost_after_s))
        else:
            raise ConfigError(f"camera backend {type(config).__name__} has no CameraSource; "
                              f"use !SimCamera, !ReplayCamera or !RealSenseCamera")
        for name in CAMERA_PORTS:
            builder.ExportOutput(source.GetOutputPort(name), name)
        self._device = source if isinstance(source, DeviceCamera) else None
        if self._device is not None:
            builder.ExportOutput(source.GetOutputPort("camera_status"), "camera_status")
        #: The camera's identity, which a calibration records: SIM_SERIAL for the
        #: simulation, the device's serial, "" when unknown (a replay folder).
        self.serial = (SIM_SERIAL if isinstance(config, SimCamera) else
                       self._device.serial if self._device is not None else "")
        self.depth_intrinsics = source.depth_intrinsics
        self.color_intrinsics = source.color_intrinsics
        self.scale = np.asarray(getattr(source, "scale", scale), float)
        self.rate_hz = (float(config.rate_hz) if isinstance(config, SimCamera) else
                        source.recording.rate_hz if isinstance(config, ReplayCamera) else
                        source.rate_hz)
        builder.BuildInto(self)

    def close(self) -> None:
        """Stop a device camera (nothing to do for the others)."""
        if self._device is not None:
            self._device.close()


def ideal_depth(diagram: Diagram, camera: CameraSource, context) -> np.ndarray | None:
    """The rendered, noise-free depth (H, W) [m] of a SimCamera (None for replay)."""
    try:
        sensor = camera.GetSubsystemByName("depth_sensor")
    except RuntimeError:
        return None
    sub = sensor.GetMyContextFromRoot(context)
    return np.array(sensor.depth_image_32F_output_port().Eval(sub).data[..., 0])
