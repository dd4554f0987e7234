"""Parts of the generated models: a shape with its visual, collision and mass, as SDFormat.

Every body of the scene's models is a list of :class:`Part`; `link_sdf`
writes one as an SDFormat link with the parts' composite inertia.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.math import RollPitchYaw
from pydrake.multibody.tree import UnitInertia

#: Colours (rgba) shared by the models.
ALUMINIUM = (0.72, 0.74, 0.78, 1.0)
SERVO_BLACK = (0.12, 0.12, 0.14, 1.0)
SHINAI_WHITE = (0.92, 0.9, 0.82, 1.0)
MARKER_GREEN = (0.1, 0.8, 0.25, 1.0)
GREY = (0.55, 0.55, 0.57, 1.0)
MDF = (0.62, 0.48, 0.32, 1.0)


def _pose(xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return "<pose>" + " ".join(f"{v:.9g}" for v in (*xyz, *rpy)) + "</pose>"


def _material(rgba) -> str:
    c = " ".join(f"{v:.3g}" for v in rgba)
    return f"<material><diffuse>{c}</diffuse><ambient>{c}</ambient></material>"


def _shape(kind: str, size) -> str:
    if kind == "box":
        return "<box><size>" + " ".join(f"{v:.9g}" for v in size) + "</size></box>"
    if kind == "cylinder":
        return f"<cylinder><radius>{size[0]:.9g}</radius><length>{size[1]:.9g}</length></cylinder>"
    if kind == "sphere":
        return f"<sphere><radius>{size[0]:.9g}</radius></sphere>"
    raise ValueError(kind)


@dataclass
class Part:
    """One shape of a body: a visual, optionally a collision, and its mass."""
    name: str
    kind: str                 # box | cylinder | sphere
    size: tuple               # box (x, y, z); cylinder (r, length along z); sphere (r,)
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    rgba: tuple = (0.7, 0.7, 0.72, 1.0)
    mass_kg: float = 0.0
    collide: bool = True
    visual: bool = True
    # Coulomb friction of the collision geometry (None: Drake's default).
    friction: float | None = None

    def unit_inertia(self) -> UnitInertia:
        if self.kind == "box":
            return UnitInertia.SolidBox(*self.size)
        if self.kind == "cylinder":
            return UnitInertia.SolidCylinder(self.size[0], self.size[1], [0, 0, 1])
        return UnitInertia.SolidSphere(self.size[0])

    def sdf(self) -> str:
        out = []
        geom = f"<geometry>{_shape(self.kind, self.size)}</geometry>"
        pose = _pose(self.xyz, self.rpy)
        if self.visual:
            out.append(f'<visual name="{self.name}">{pose}{geom}{_material(self.rgba)}</visual>')
        if self.collide:
            props = ""
            if self.friction is not None:
                props = ("<drake:proximity_properties>"
                         f"<drake:mu_dynamic>{self.friction:.3g}</drake:mu_dynamic>"
                         f"<drake:mu_static>{self.friction:.3g}</drake:mu_static>"
                         "</drake:proximity_properties>")
            out.append(f'<collision name="{self.name}">{pose}{geom}{props}</collision>')
        return "".join(out)


def _inertial_sdf(parts: list[Part]) -> str:
    """Composite inertia of the parts' masses, about the body's CoM."""
    mass, moment, I_origin = 0.0, np.zeros(3), np.zeros((3, 3))
    for p in parts:
        if p.mass_kg <= 0:
            continue
        R = RollPitchYaw(p.rpy).ToRotationMatrix().matrix()
        G = p.unit_inertia().CopyToFullMatrix3()
        c = np.array(p.xyz, float)
        I_origin += p.mass_kg * (R @ G @ R.T + c @ c * np.eye(3) - np.outer(c, c))
        mass += p.mass_kg
        moment += p.mass_kg * c
    if mass == 0:
        return ""
    com = moment / mass
    I_com = I_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))
    return (f"<inertial>{_pose(com)}<mass>{mass:.9g}</mass><inertia>"
            f"<ixx>{I_com[0,0]:.9g}</ixx><ixy>{I_com[0,1]:.9g}</ixy><ixz>{I_com[0,2]:.9g}</ixz>"
            f"<iyy>{I_com[1,1]:.9g}</iyy><iyz>{I_com[1,2]:.9g}</iyz><izz>{I_com[2,2]:.9g}</izz>"
            f"</inertia></inertial>")


def link_sdf(name: str, parts: list[Part], pose_xml: str = "") -> str:
    return (f'<link name="{name}">{pose_xml}{_inertial_sdf(parts)}'
            + "".join(p.sdf() for p in parts) + "</link>")
