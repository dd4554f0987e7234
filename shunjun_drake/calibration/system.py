"""CameraToArm: the Drake system that maps detected targets from C into A."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from shunjun_drake.calibration.io import Calibration, CameraArmTransform
from shunjun_drake.geometry import ObstacleSet


@dataclass
class ArmTarget:
    """A detected target in the arm frame A (what the strike selector consumes)."""

    kind: str                    # "men", "kote", "do", or the detector's label
    position_A: np.ndarray       # (3,) [m]
    covariance_A: np.ndarray     # (3, 3) [m^2]
    point_count: int = 0
    colour_fraction: float = 0.0


def target_to_arm(target, transform: CameraArmTransform) -> ArmTarget:
    """Map one camera-frame target to A.

    Works with perception's Target (``position_C``, ``covariance``) and, for
    other detectors, any object with a ``position`` attribute.
    """
    p_C = getattr(target, "position_C", None)
    if p_C is None:
        p_C = target.position
    cov_C = getattr(target, "covariance", None)
    cov_C = np.zeros((3, 3)) if cov_C is None else np.asarray(cov_C, float)
    return ArmTarget(kind=str(getattr(target, "kind", "")),
                     position_A=transform.to_arm(np.asarray(p_C, float)),
                     covariance_A=transform.covariance_to_arm(cov_C),
                     point_count=int(getattr(target, "point_count", 0)),
                     colour_fraction=float(getattr(target, "colour_fraction", 0.0)))


def obstacles_to_arm(obstacles: ObstacleSet, transform: CameraArmTransform) -> ObstacleSet:
    """The camera's ObstacleSet (frame C) with every box mapped into A."""
    if obstacles.frame != "C":
        raise ValueError(f"obstacles are in frame {obstacles.frame!r}, expected the camera's C")
    return obstacles.mapped(transform.M_AC, -transform.M_AC @ transform.t, "A")


class CameraToArm(LeafSystem):
    """Map targets seen by the camera into the arm frame with a calibration.

    .. pydrake_system::

        name: CameraToArm
        input_ports:
        - targets_C
        - obstacles_C (optional)
        output_ports:
        - targets_A
        - obstacles_A

    ``targets_C`` is an AbstractValue holding a list of targets (perception's
    Target: ``kind``, ``position_C`` (3,), ``covariance`` (3, 3), ...);
    ``targets_A`` a list of ArmTarget. The map is p_A = R^T S^-1 (p_C - t).
    ``obstacles_C``: the detector's ObstacleSet (shunjun_drake.geometry) in C;
    ``obstacles_A`` each box mapped into A (enclosing its image under the map; an
    unmeasured set while the input is unconnected).
    """

    def __init__(self, calibration: Calibration | CameraArmTransform):
        super().__init__()
        self._transform = (calibration.transform() if isinstance(calibration, Calibration)
                           else calibration)
        self._targets_C = self.DeclareAbstractInputPort("targets_C", AbstractValue.Make([]))
        self.DeclareAbstractOutputPort("targets_A", lambda: AbstractValue.Make([]),
                                       self._calc_targets_A)
        self._obstacles_C = self.DeclareAbstractInputPort("obstacles_C",
                                                          AbstractValue.Make(ObstacleSet()))
        self.DeclareAbstractOutputPort("obstacles_A", lambda: AbstractValue.Make(ObstacleSet()),
                                       self._calc_obstacles_A)

    @property
    def transform(self) -> CameraArmTransform:
        return self._transform

    def _calc_targets_A(self, context, output) -> None:
        targets = self._targets_C.Eval(context) if self._targets_C.HasValue(context) else []
        output.set_value([target_to_arm(t, self._transform) for t in targets])

    def _calc_obstacles_A(self, context, output) -> None:
        if not self._obstacles_C.HasValue(context):
            output.set_value(ObstacleSet(frame="A"))
            return
        output.set_value(obstacles_to_arm(self._obstacles_C.Eval(context), self._transform))

    @staticmethod
    def AddToBuilder(builder, calibration, *, targets_C_port=None,
                     obstacles_C_port=None) -> "CameraToArm":
        """Add the system, connect ``targets_C_port`` and ``obstacles_C_port`` when given,
        and return it."""
        system = builder.AddSystem(CameraToArm(calibration))
        system.set_name("camera_to_arm")
        if targets_C_port is not None:
            builder.Connect(targets_C_port, system.GetInputPort("targets_C"))
        if obstacles_C_port is not None:
            builder.Connect(obstacles_C_port, system.GetInputPort("obstacles_C"))
        return system
