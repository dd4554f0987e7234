"""Who touched what: the HitMonitor system and strike classification.

Every `period_s` the monitor reads the plant's contact results and records
each new contact episode between an arm part and anything else (time, the
arm's part, the other part, penetration, point). `classify_strike`
then tells a valid hit (the shinai's valid part on the intended target and
nothing else touched) from a hit with the wrong part, a foul (the arm touched
a non-target: the opponent's body, shinai, tsuba, our stand, camera or floor)
and a miss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake import scene
from shunjun_drake.rules import TARGET_KINDS, TECHNIQUE_TARGET, TSUKI_TIP_TOLERANCE_M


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
        return self.other_model == scene.OPPONENT_MODEL_NAME and self.other_part in TARGET_KINDS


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


_SHINAI_PARTS = (scene.SHINAI_VALID,) + scene.SHINAI_OTHER


class ProximityParts:
    """The scene's proximity geometries by (model, part) name, which are the arm's, and
    where the shinai tip is (for a contact's distance from the tip along the shinai)."""

    def __init__(self, scene_graph, plant):
        inspector = scene_graph.model_inspector()
        #: GeometryId -> (model name, part name).
        self.names = {}
        #: The arm's GeometryIds.
        self.arm = set()
        #: Index of the shinai body, and the tip's z in it [m].
        self.shinai_body_index = None
        self.tip_length_m = None
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            model, _, part = inspector.GetName(gid).partition("::")
            self.names[gid] = (model, part)
            if model == scene.ARM_MODEL_NAME:
                self.arm.add(gid)
                if part == scene.SHINAI_VALID:
                    body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
                    self.shinai_body_index = int(body.index())
                    # The tip is the far end of the valid part's cylinder.
                    self.tip_length_m = (inspector.GetPoseInFrame(gid).translation()[2]
                                         + inspector.GetShape(gid).length() / 2)

    def tip_distance_m(self, part: str, p_W: np.ndarray, X_WS: RigidTransform) -> float:
        """Distance of p_W from the shinai tip along the shinai when `part` is on the
        shinai (X_WS: the shinai body's pose), else NaN."""
        if part not in _SHINAI_PARTS:
            return float("nan")
        return float(self.tip_length_m - (X_WS.inverse() @ p_W)[2])


class HitMonitor(LeafSystem):
    """Records contacts between the arm and everything else, from the plant's contact results.

    .. pydrake_system::

        name: HitMonitor
        input_ports:
        - contact_results
        - body_poses
        output_ports:
        - contacts

    ``contacts``: list[Contact] sorted by time, one per contact episode of an
    arm-part/other-part pair (the other part may be the arm's own, a foul; the
    first `max_episodes` of each pair), so one run can hold several strikes
    (see `contacts_between`). Reading the plant's own (sampled) contact
    results costs almost nothing; a contact is a
    penetration the contact solver resolved.
    """

    def __init__(self, scene_graph, plant, *, period_s: float = 0.004, max_episodes: int = 8,
                 rejoin_s: float = 0.05):
        super().__init__()
        self._parts = parts = ProximityParts(scene_graph, plant)
        self._names, self._arm = parts.names, parts.arm
        self._shinai_index = parts.shinai_body_index
        self._contact_results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        # A fixed table, one row per (arm part, other part) pair and up to
        # `max_episodes` contact episodes each (an episode starts when the pair
        # touches after `rejoin_s` without touching, so a shinai that bounces
        # on a target is one strike): start time (NaN = none), penetration,
        # point (3), tip distance; then the time the pair last touched.
        # Discrete state keeps the per-step cost tiny (unrestricted updates
        # copy the whole diagram state).
        self._arm_ids = sorted(self._arm, key=lambda g: g.get_value())
        self._other_ids = sorted((g for g in self._names if g not in self._arm),
                                 key=lambda g: g.get_value())
        self._row = {}
        for ga in self._arm_ids:
            for gb in self._other_ids:
                self._row[(ga, gb)] = len(self._row)
        # The arm touching itself (pairs the plant does not filter) is a foul too.
        for i, ga in enumerate(self._arm_ids):
            for gb in self._arm_ids[i + 1:]:
                self._row[(ga, gb)] = len(self._row)
        self._episodes = max_episodes
        self._cols = max_episodes * _EPISODE + 1
        self._rejoin_s = rejoin_s
        table = np.full((len(self._row), self._cols), np.nan)
        table[:, -1] = -np.inf
        self._table = self.DeclareDiscreteState(table.ravel())
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort("contacts", lambda: AbstractValue.Make([]),
                                       self._calc_contacts,
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _update(self, context, discrete_state):
        results = self._contact_results.Eval(context)
        n = results.num_point_pair_contacts()
        if n == 0:
            return EventStatus.DidNothing()
        now = context.get_time()
        table = np.array(context.get_discrete_state(self._table).value()).reshape(-1, self._cols)
        touching = set()
        for i in range(n):
            info = results.point_pair_contact_info(i)
            pair = info.point_pair()
            a, b = pair.id_A, pair.id_B
            if a not in self._arm and b not in self._arm:
                continue
            if b in self._arm and (a not in self._arm or b.get_value() < a.get_value()):
                a, b = b, a
            row = self._row[(a, b)]
            if row in touching:
                continue
            touching.add(row)
            last = table[row, -1]
            table[row, -1] = now
            if now - last <= self._rejoin_s:
                continue  # the same episode goes on
            free = np.flatnonzero(np.isnan(table[row, 0:-1:_EPISODE]))
            if free.size == 0:
                continue  # episodes full: the first max_episodes are kept
            p_W = np.array(info.contact_point())
            part = self._names[a][1]
            tip = (self._parts.tip_distance_m(
                part, p_W, self._body_poses.Eval(context)[self._shinai_index])
                if part in _SHINAI_PARTS else np.nan)
            k = free[0] * _EPISODE
            table[row, k:k + _EPISODE] = [now, -pair.depth, *p_W, tip]
        if not touching:
            return EventStatus.DidNothing()
        discrete_state.set_value(int(self._table), table.ravel())
        return EventStatus.Succeeded()

    def _calc_contacts(self, context, output):
        table = context.get_discrete_state(self._table).value().reshape(-1, self._cols)
        out = []
        for (a, b), row in self._row.items():
            other_model, other_part = self._names[b]
            for k in range(0, self._cols - 1, _EPISODE):
                r = table[row, k:k + _EPISODE]
                if np.isnan(r[0]):
                    break
                out.append(Contact(float(r[0]), self._names[a][1], other_model, other_part,
                                   float(r[1]), np.array(r[2:5]), float(r[5])))
        out.sort(key=lambda c: c.time_s)
        output.set_value(out)


#: Columns of one contact episode in the HitMonitor's table.
_EPISODE = 6


def contacts_between(contacts: list[Contact], t0_s: float, t1_s: float) -> list[Contact]:
    """The contacts that started within [t0_s, t1_s) (one strike of several)."""
    return [c for c in contacts if t0_s <= c.time_s < t1_s]
