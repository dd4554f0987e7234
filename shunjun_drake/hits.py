"""Who touched what: the HitMonitor system and strike classification.

Every `period_s` the monitor asks the SceneGraph for geometry pairs closer
than `contact_distance_m` that involve the arm, and records each new contact
(time, the arm's part, the other part, distance, point). `classify_strike`
then tells a valid hit (the shinai's valid part on the intended target and
nothing else touched) from a hit with the wrong part, a foul (the arm touched
a non-target: the opponent's body, shinai, tsuba, our stand, camera or floor)
and a miss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject, Role
from pydrake.systems.framework import EventStatus, LeafSystem

from . import scene

#: Techniques and the target each one scores on.
TECHNIQUE_TARGET = {"men": "men", "kote": "kote", "do": "do", "tsuki": "men"}
#: Tsuki must land with the tip: the contact point within this of the tip [m].
TSUKI_TIP_TOLERANCE_M = 0.02


@dataclass
class Contact:
    """One arm part touching one other part, first seen at `time_s`."""
    time_s: float
    arm_part: str            # e.g. "shinai_valid", "tsuba", "elbow_servo"
    other_model: str         # "opponent", "stand", "camera"
    other_part: str          # e.g. "men", "body", "floor"
    distance_m: float        # signed distance when first seen (<= 0 is penetration)
    point_W: np.ndarray = field(default_factory=lambda: np.zeros(3))  # on the arm part
    tip_distance_m: float = float("nan")  # from the shinai tip along the shinai, if on it

    @property
    def on_target(self) -> bool:
        return self.other_model == scene.OPPONENT_MODEL_NAME and self.other_part in scene.TARGET_KINDS


@dataclass
class StrikeOutcome:
    """The verdict on one strike."""
    result: str              # "valid_hit" | "wrong_part" | "foul" | "miss"
    technique: str
    target: str
    first_hit_time_s: float = float("nan")
    contacts: list[Contact] = field(default_factory=list)
    message: str = ""

    @property
    def valid(self) -> bool:
        return self.result == "valid_hit"


def classify_strike(contacts: list[Contact], technique: str) -> StrikeOutcome:
    """Judge a strike from the contacts recorded during it."""
    if technique not in TECHNIQUE_TARGET:
        raise ValueError(f"unknown technique {technique!r}; valid: {sorted(TECHNIQUE_TARGET)}")
    target = TECHNIQUE_TARGET[technique]
    fouls = [c for c in contacts if not c.on_target]
    on_target = [c for c in contacts if c.on_target and c.other_part == target]
    other_targets = [c for c in contacts if c.on_target and c.other_part != target]

    def valid_part(c: Contact) -> bool:
        if c.arm_part != scene.SHINAI_VALID:
            return False
        return technique != "tsuki" or c.tip_distance_m <= TSUKI_TIP_TOLERANCE_M

    good = [c for c in on_target if valid_part(c)]
    if fouls:
        c = fouls[0]
        return StrikeOutcome("foul", technique, target, contacts=contacts,
                             message=f"{c.arm_part} touched {c.other_model}::{c.other_part} "
                                     f"at t={c.time_s:.3f} s")
    bad = [c for c in on_target + other_targets if not valid_part(c)]
    if bad:
        c = bad[0]
        return StrikeOutcome("wrong_part", technique, target, contacts=contacts,
                             message=f"{c.other_part} touched by {c.arm_part} "
                                     f"(tip distance {c.tip_distance_m:.3f} m) at t={c.time_s:.3f} s")
    if good:
        return StrikeOutcome("valid_hit", technique, target, good[0].time_s, contacts,
                             message=f"{target} hit by the valid part at t={good[0].time_s:.3f} s")
    if other_targets:
        c = other_targets[0]
        return StrikeOutcome("miss", technique, target, contacts=contacts,
                             message=f"hit {c.other_part}, not the declared {target}")
    return StrikeOutcome("miss", technique, target, contacts=contacts, message="nothing touched")


class HitMonitor(LeafSystem):
    """Records contacts between the arm and everything else.

    .. pydrake_system::

        name: HitMonitor
        input_ports:
        - query_object
        output_ports:
        - contacts

    ``contacts``: list[Contact], each arm-part/other-part pair once, at its
    first contact.
    """

    def __init__(self, scene_graph, plant, *, period_s: float = 0.002,
                 contact_distance_m: float = 5e-4):
        super().__init__()
        inspector = scene_graph.model_inspector()
        self._names = {}
        self._arm = set()
        shinai_frame = None
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            model, _, part = inspector.GetName(gid).partition("::")
            self._names[gid] = (model, part)
            if model == scene.ARM_MODEL_NAME:
                self._arm.add(gid)
                if part == scene.SHINAI_VALID:
                    shinai_frame = inspector.GetFrameId(gid)
        self._tip_length = None
        if shinai_frame is not None:
            body = plant.GetBodyFromFrameId(shinai_frame)
            self._shinai_frame_id = shinai_frame
            # Tip = (0, 0, L4) in the shinai body frame; L4 from the valid part's pose.
            for gid in self._arm:
                if self._names[gid][1] == scene.SHINAI_VALID:
                    X_BG = inspector.GetPoseInFrame(gid)
                    shape = inspector.GetShape(gid)
                    self._tip_length = X_BG.translation()[2] + shape.length() / 2
            del body
        self._dmax = contact_distance_m
        self._query = self.DeclareAbstractInputPort("query_object", AbstractValue.Make(QueryObject()))
        self._log = self.DeclareAbstractState(AbstractValue.Make([]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareStateOutputPort("contacts", self._log)

    def _update(self, context, state):
        query = self._query.Eval(context)
        pairs = query.ComputeSignedDistancePairwiseClosestPoints(self._dmax)
        log = list(context.get_abstract_state(int(self._log)).get_value())
        seen = {(c.arm_part, c.other_model, c.other_part) for c in log}
        inspector = query.inspector()
        t = context.get_time()
        for pair in pairs:
            a, b = pair.id_A, pair.id_B
            if a in self._arm and b in self._arm:
                continue
            if a not in self._arm and b not in self._arm:
                continue
            if b in self._arm:
                a, b = b, a
                p_arm = pair.p_BCb
            else:
                p_arm = pair.p_ACa
            arm_part = self._names[a][1]
            other_model, other_part = self._names[b]
            key = (arm_part, other_model, other_part)
            if key in seen:
                continue
            seen.add(key)
            frame = inspector.GetFrameId(a)
            X_WF = query.GetPoseInWorld(frame)
            X_FG = inspector.GetPoseInFrame(a)
            p_F = X_FG @ p_arm
            tip = float("nan")
            if self._tip_length is not None and frame == self._shinai_frame_id:
                tip = float(self._tip_length - p_F[2])
            log.append(Contact(t, arm_part, other_model, other_part, float(pair.distance),
                               X_WF @ p_F, tip))
        state.get_mutable_abstract_state(int(self._log)).set_value(log)
        return EventStatus.Succeeded()
