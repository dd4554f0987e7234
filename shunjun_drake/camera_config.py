"""Scenario configuration of the camera backends (the CameraSource system is in camera.py)."""


from dataclasses import dataclass


@dataclass
class NoCamera:
    """No camera in the diagram (fast simulations, the real robot without perception)."""


@dataclass
class SimCamera:
    """Render the scene with Drake's RgbdSensor: a DS325-like ToF camera."""
    # Frame rate [Hz].
    rate_hz: float = 30.0
    # Depth image size [px].
    depth_width: int = 320
    depth_height: int = 240
    # Colour image size [px].
    color_width: int = 640
    color_height: int = 480
    # Horizontal field of view of the depth camera [deg] (DS325: about 74).
    depth_fov_x_deg: float = 74.0


@dataclass
class ReplayCamera:
    """Play back frames recorded to disk (see camera.py for the folder format)."""
    # Folder holding the recording.
    folder: str = ""
    # Loop at the end of the recording.
    loop: bool = True
