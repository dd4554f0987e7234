"""CameraSource: the RGB-D camera, simulated with Drake's renderer, replayed from recordings,
or a device (RealSense)."""

from shunjun_drake.camera.config import (  # noqa: F401
    SIM_SERIAL,
    Distractor,
    MirrorCamera,
    NoCamera,
    RealSenseCamera,
    ReplayCamera,
    SimCamera,
)
from shunjun_drake.camera.device import (  # noqa: F401
    CAMERA_STATES,
    CameraLost,
    CameraStatus,
    DeviceCamera,
    DeviceFrame,
    DeviceInfo,
)
from shunjun_drake.camera.distractors import add_distractors  # noqa: F401
from shunjun_drake.camera.frames import (  # noqa: F401
    CameraFrame,
    Intrinsics,
    backproject,
    color_intrinsics,
    depth_intrinsics,
    empty_frame,
    organized_cloud,
)
from shunjun_drake.camera.framesource import CAMERA_PORTS, FrameSource  # noqa: F401
from shunjun_drake.camera.realsense import RealSenseBackend  # noqa: F401
from shunjun_drake.camera.recording import (  # noqa: F401
    FORMAT_NAME,
    FORMAT_VERSION,
    FrameRecorder,
    Recording,
    RecordingWriter,
    load_recording,
)
from shunjun_drake.camera.sources import (  # noqa: F401
    DEVICE_BACKENDS,
    RENDERER_NAME,
    CameraSource,
    ReplayFrames,
    SimToFCamera,
    ensure_renderer,
    ideal_depth,
)
from shunjun_drake.camera.status import FrameGate, FrameGateStatus  # noqa: F401
from shunjun_drake.camera.tof import tof_measurement  # noqa: F401
