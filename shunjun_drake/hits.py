"""Who touched what: the HitMonitor system and strike classification.

Every `period_s` the monitor reads the plant's contact results and records
each new contact episode between an arm part and anything else (time, the
arm's part, the other part, penetration, point). `classify_strike`
then tells a valid hit (the shinai's valid part on the intended target and
nothing else touched) from a hit with the wrong part, a foul (the arm touched
a non-target: the opponent's body, shinai, tsuba, our stand, camera or floor;
or any contact harder than the servos and the shinai take, `MAX_CONTACT_FORCE_N`:
a breakage) and a miss. Each episode also carries the impact: its peak contact
force, its impulse and the shinai tip's speed when it began.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake import scene
from shunjun_drake.rules import TARGET_KINDS, TECHNIQUE_TARGET, TSUKI_TIP_TOLERANCE_M

#: The hardest contact the arm may make [N]: a harder one is a breakage, a foul. An
#: estimate (check it on the robot): a shinai takes far more (a kendoka's men lands at
#: several hundred N); the weak link is the servos' gear trains, which take the
#: blow's moment for the few ms of the impact (on the valid part, ~0.25 m from the
#: wrist, 100 N is 25 N m). The simulated strikes at 1.5 m/s peak at 23-30 N (men,
#: kote, do) and 69 N (tsuki, along the shinai); touches at rest at 18-44 N.
MAX_CONTACT_FORCE_N = 100.0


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
    peak_force_n: float = 0.0             # the largest contact force of the episode [N]
    impulse_n_s: float = 0.0              # the contact force integrated over it [N s]
    tip_speed_m_s: float = float("nan")   # the shinai tip's speed when it began, if on it
    # The hardest contact the arm may make (the monitor's); harder is a breakage [N].
    force_limit_n: float = MAX_CONTACT_FORCE_N

    @property
    def broke(self) -> bool:
        return self.peak_force_n > self.force_limit_n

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

    @property
    def tip_speed_m_s(self) -> float:
        """The shinai tip's speed when it first touched a target [m/s] (NaN: none)."""
        on = [c for c in self.contacts if c.on_target]
        return on[0].tip_speed_m_s if on else float("nan")

    @property
    def peak_force_n(self) -> float:
        """The hardest contact of the strike [N] (0: nothing touched)."""
        return max((c.peak_force_n for c in self.contacts), default=0.0)


def classify_strike(contacts: list[Contact], technique: str) -> StrikeOutcome:
    """Judge a strike from the contacts recorded during it."""
    if technique not in TECHNIQUE_TARGET:
        raise ValueError(f"unknown technique {technique!r}; valid: {sorted(TECHNIQUE_TARGET)}")
    target = TECHNIQUE_TARGET[technique]
    fouls = [c for c in contacts if not c.on_target or c.broke]
    on_target = [c for c in contacts if c.on_target and c.other_part == target]
    other_targets = [c for c in contacts if c.on_target and c.other_part != target]

    def valid_part(c: Contact) -> bool:
        if c.arm_part != scene.SHINAI_VALID:
            return False
        return technique != "tsuki" or c.tip_distance_m <= TSUKI_TIP_TOLERANCE_M

    good = [c for c in on_target if valid_part(c)]
    if fouls:
        c = fouls[0]
        if c.on_target:
            return StrikeOutcome("foul", technique, target, contacts=contacts,
                                 message=f"{c.arm_part} struck {c.other_part} with "
                                         f"{c.peak_force_n:.0f} N at t={c.time_s:.3f} s: more "
                                         f"than the {c.force_limit_n:.0f} N it takes (a breakage)")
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


#: The shinai's proximity parts (the valid part and the rest).
SHINAI_PARTS = (scene.SHINAI_VALID,) + scene.SHINAI_OTHER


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
        if part not in SHINAI_PARTS:
            return float("nan")
        return float(self.tip_length_m - (X_WS.inverse() @ p_W)[2])


class HitMonitor(LeafSystem):
    """Records contacts between the arm and everything else, from the plant's contact results.

    .. pydrake_system::

        name: HitMonitor
        input_ports:
        - contact_results
        - body_poses
        - body_spatial_velocities
        output_ports:
        - contacts

    ``contacts``: list[Contact] sorted by time, one per contact episode of an
    arm-part/other-part pair (the other part may be the arm's own, a foul; the
    newest `max_episodes` of each pair: a ring, so a long bout's late strikes are
    recorded too; a reader that wants them all reads the port at least every
    `max_episodes` episodes of a pair, e.g. at each strike's start, into a
    `ContactLog`), so one run can hold several strikes (see `contacts_between`).
    Reading the plant's own (sampled) contact results costs almost nothing; a
    contact is a penetration the contact solver resolved. Each episode's peak force and
    impulse are of the contact force summed over the pair's contact points at
    each sample (with `period_s` the plant's step, every step's force, the
    impulse of the step over its length); ``body_spatial_velocities`` gives the
    tip's speed when it began (at the sample before it was seen; unconnected: NaN). A contact of more than
    `max_force_n` is a breakage (`Contact.broke`).
    """

    def __init__(self, scene_graph, plant, *, period_s: float = 0.004, max_episodes: int = 8,
                 rejoin_s: float = 0.05, max_force_n: float = MAX_CONTACT_FORCE_N):
        super().__init__()
        self._period = period_s
        self._max_force = max_force_n
        self._parts = parts = ProximityParts(scene_graph, plant)
        self._names, self._arm = parts.names, parts.arm
        self._shinai_index = parts.shinai_body_index
        self._tip_length = parts.tip_length_m
        self._contact_results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._body_velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        # A fixed table, one row per (arm part, other part) pair and a ring of the
        # newest `max_episodes` contact episodes each (an episode starts when the pair
        # touches after `rejoin_s` without touching, so a shinai that bounces
        # on a target is one strike): start time (NaN = none), penetration,
        # point (3), tip distance, peak force, impulse, tip speed; then the time the
        # pair last touched.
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
        self._cols = max_episodes * _EPISODE + 1
        self._rejoin_s = rejoin_s
        table = np.full((len(self._row), self._cols), np.nan)
        table[:, -1] = -np.inf
        self._table = self.DeclareDiscreteState(table.ravel())
        # The shinai tip's speed at the last sample: a contact is first seen in the
        # sample after the step that resolved it, at the speed that step left.
        self._tip_speed = self.DeclareDiscreteState(np.full(1, np.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort("contacts", lambda: AbstractValue.Make([]),
                                       self._calc_contacts,
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _shinai_tip_speed(self, context) -> float:
        if not self._body_velocities.HasValue(context) or self._shinai_index is None:
            return np.nan
        X_WS = self._body_poses.Eval(context)[self._shinai_index]
        V = self._body_velocities.Eval(context)[self._shinai_index]
        r = X_WS.rotation() @ np.array([0.0, 0.0, self._tip_length])
        return float(np.linalg.norm(V.translational() + np.cross(V.rotational(), r)))

    def _update(self, context, discrete_state):
        before = context.get_discrete_state(self._tip_speed).get_value()[0]
        discrete_state.set_value(int(self._tip_speed), [self._shinai_tip_speed(context)])
        results = self._contact_results.Eval(context)
        n = results.num_point_pair_contacts()
        if n == 0:
            return EventStatus.Succeeded()
        now = context.get_time()
        table = np.array(context.get_discrete_state(self._table).value()).reshape(-1, self._cols)
        force = {}          # row -> the pair's contact force this sample (W) [N]
        for i in range(n):
            info = results.point_pair_contact_info(i)
            pair = info.point_pair()
            a, b = pair.id_A, pair.id_B
            if a not in self._arm and b not in self._arm:
                continue
            if b in self._arm and (a not in self._arm or b.get_value() < a.get_value()):
                a, b = b, a
            row = self._row[(a, b)]
            if row in force:
                force[row] = force[row] + np.asarray(info.contact_force())
                continue
            force[row] = np.asarray(info.contact_force())
            if not begin_episode(table, row, now, self._rejoin_s):
                continue  # the same episode goes on
            p_W = np.array(info.contact_point())
            part = self._names[a][1]
            tip, speed = np.nan, np.nan
            if part in SHINAI_PARTS:
                tip = self._parts.tip_distance_m(
                    part, p_W, self._body_poses.Eval(context)[self._shinai_index])
                speed = before
            k = current_episode(table, row)
            table[row, k + 1:k + _EPISODE] = [-pair.depth, *p_W, tip, 0.0, 0.0, speed]
        if not force:
            return EventStatus.Succeeded()
        for row, f in force.items():
            add_force(table, row, now, float(np.linalg.norm(f)), self._period)
        discrete_state.set_value(int(self._table), table.ravel())
        return EventStatus.Succeeded()

    def _calc_contacts(self, context, output):
        table = context.get_discrete_state(self._table).value().reshape(-1, self._cols)
        out = []
        for (a, b), row in self._row.items():
            other_model, other_part = self._names[b]
            for r in episodes(table, row):
                out.append(Contact(float(r[0]), self._names[a][1], other_model, other_part,
                                   float(r[1]), np.array(r[2:5]), float(r[5]), float(r[6]),
                                   float(r[7]), float(r[8]), self._max_force))
        out.sort(key=lambda c: c.time_s)
        output.set_value(out)


#: Columns of one contact episode in the HitMonitor's table, and where its peak force
#: (then its impulse) sits.
_EPISODE = 9
_PEAK = 6


def begin_episode(table: np.ndarray, row: int, now: float, rejoin_s: float) -> bool:
    """Mark `row`'s pair touching at `now`; True when that begins a new episode (its
    start time written into a free slot of the ring, else over the oldest episode),
    False when it goes on with the last (touched within `rejoin_s`)."""
    touched = now - table[row, -1] <= rejoin_s
    table[row, -1] = now
    if touched:
        return False
    starts = table[row, 0:-1:_EPISODE]
    free = np.flatnonzero(np.isnan(starts))
    k = (free[0] if free.size else int(np.argmin(starts))) * _EPISODE
    table[row, k:k + _EPISODE] = np.nan
    table[row, k] = now
    table[row, k + _PEAK:k + _PEAK + 2] = 0.0
    return True


def current_episode(table: np.ndarray, row: int) -> int:
    """The column where `row`'s newest episode begins."""
    return int(np.nanargmax(table[row, 0:-1:_EPISODE])) * _EPISODE


def add_force(table: np.ndarray, row: int, now: float, force_n: float, period_s: float) -> None:
    """Add one sample's contact force [N] to `row`'s episode going on at `now` (its peak,
    and its impulse over the sample's `period_s`)."""
    if table[row, -1] != now:
        return
    k = current_episode(table, row)
    table[row, k + _PEAK] = max(table[row, k + _PEAK], force_n)
    table[row, k + _PEAK + 1] += force_n * period_s


def episodes(table: np.ndarray, row: int) -> list[np.ndarray]:
    """`row`'s recorded episodes (time, penetration, point (3), tip distance, peak force,
    impulse, tip speed), oldest first."""
    rows = [table[row, k:k + _EPISODE] for k in range(0, table.shape[1] - 1, _EPISODE)]
    return sorted((r for r in rows if not np.isnan(r[0])), key=lambda r: r[0])


class ContactLog:
    """Every contact episode seen over several reads of the HitMonitor's `contacts` (its
    ring keeps each pair's newest episodes only): read it at each strike's start and
    at the end, and the bout's contacts are all kept, each at its latest figures."""

    def __init__(self):
        self._seen: dict[tuple, Contact] = {}

    def add(self, contacts: list[Contact]) -> None:
        for c in contacts:
            self._seen[(c.time_s, c.arm_part, c.other_model, c.other_part)] = c

    def contacts(self) -> list[Contact]:
        return sorted(self._seen.values(), key=lambda c: c.time_s)


def contacts_between(contacts: list[Contact], t0_s: float, t1_s: float) -> list[Contact]:
    """The contacts that started within [t0_s, t1_s) (one strike of several)."""
    return [c for c in contacts if t0_s <= c.time_s < t1_s]
