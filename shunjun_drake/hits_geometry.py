"""The hit judge of hardware in the loop: contacts from the mirror plant's geometry.

On the real station the plant is a geometry-only mirror placed by the servos'
replies: nothing pushes back, the shinai goes into the men as far as the
servos take it, so there are no contact results to read. `GeometryJudge`
replays the recorded arm positions through the same geometry instead: at every
sample it asks the SceneGraph for the signed distances between the arm's
proximity geometries and everything else (``ComputeSignedDistancePairwiseClosestPoints``,
the plant's collision filters applied, as the simulated contacts are), and a
pair at or below ``touch_m`` starts a contact episode as the HitMonitor's do
(a pair that touches again within ``rejoin_s`` continues its episode). The
contacts are :class:`~shunjun_drake.hits.Contact` records, judged per strike by
the same `classify_strike` as in simulation. An opponent that moves (the
scenario's ``opponent_motion``, which the loop's mirror follows) is placed at
each sample's time along the same seeded profile.

Readings, not motion: a sample that jumps more than ``glitch_rad`` away from
both of its neighbours, which agree with each other, is a reading glitch (a
reply the bus took for the servo's; the servo did not go there and back in one
period) and is left out (:attr:`GeometryJudge.glitches` counts them); a jump
that stays is motion, however fast it looks when the loop lagged.

Touches begin between samples, not at one: the readings come one servo period
apart (10 ms of bout time, more when a reply went missing), and a strike moves
the shinai ~10 mm in that time, so the first sample in which the shinai touches
the kote can already have it 10 mm through, down to the forearm the kote is worn
on -- the arm met the kote first, and the forearm only in the mirror, after a real
kote had stopped the shinai. So each episode begins when its pair first touches
between the sample it is first seen in and the one before, on the straight line
between their postures (bisection on that pair's signed distance,
``onset_tolerance_s``): the order in which pairs begin is the order the arm met
them, whichever sample each was first seen in.

Nothing stops the mirror's shinai: a strike through the target (planning/through.py)
follows through up to its penetration bound, where a real target would have stopped
the shinai at its surface, so the mirror's shinai reaches the opponent's body behind a
dō. `stopped_at_first_touch` judges what the real arm would have touched: a strike's
contacts up to the shinai's first touch of the opponent, none after it.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake import scene
from shunjun_drake.hits import (
    SHINAI_PARTS,
    Contact,
    ProximityParts,
    StrikeOutcome,
    classify_strike,
    contacts_between,
)
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.scene.motion import OpponentMotion, motion_trajectory
from shunjun_drake.scene.opponent import OpponentPlacement
from shunjun_drake.scene.placement import CameraPose, add_scene


def stopped_at_first_touch(contacts: list[Contact]) -> list[Contact]:
    """One strike's contacts (sorted by time) as a real opponent would allow them: those
    that began no later than the shinai's first touch of the opponent (that touch stops
    the arm), all of them when the shinai never touched the opponent."""
    first = next((c.time_s for c in contacts
                  if c.arm_part in SHINAI_PARTS and c.other_model == scene.OPPONENT_MODEL_NAME),
                 None)
    return list(contacts) if first is None else [c for c in contacts if c.time_s <= first]


class GeometryJudge:
    """Contacts of the arm over a recorded motion, from signed distances in its scene.

    Args:
        robot: the robot whose geometry moved (on hardware in the loop the mirror's,
            ``station.plant_robot``).
        opponent: where the opponent stands.
        camera_pose: where our camera is mounted (its body is an obstacle).
        touch_m: a pair at or below this signed distance touches [m].
        rejoin_s: a pair that touches again within this is the same episode [s].
        glitch_rad: a sample this far from both neighbours (which agree) is a glitch [rad].
        onset_tolerance_s: how finely an episode's start is placed between two samples [s].
        motion: how the opponent moved (scene/motion.py's OpponentMotion, over the
            samples' times: the loop's mirror follows it), or None: it stood still.
    """

    def __init__(self, robot: RobotParams, *, opponent: OpponentPlacement,
                 camera_pose: CameraPose | None = None, touch_m: float = 0.0,
                 rejoin_s: float = 0.05, glitch_rad: float = 0.05,
                 onset_tolerance_s: float = 1e-4, motion: OpponentMotion | None = None):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
        moving = motion is not None and motion.moving
        self._models = add_scene(plant, robot=robot, camera_pose=camera_pose, opponent=opponent,
                                 moving_opponent=moving)
        plant.Finalize()
        self._motion = motion_trajectory(motion, motion.horizon_s) if moving else None
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._plant, self._scene_graph = plant, scene_graph
        self._plant_context = plant.GetMyContextFromRoot(self._context)
        self._sg_context = scene_graph.GetMyContextFromRoot(self._context)
        self._parts = ProximityParts(scene_graph, plant)
        self._shinai = plant.get_body(BodyIndex(self._parts.shinai_body_index))
        self.touch_m = float(touch_m)
        self.rejoin_s = float(rejoin_s)
        self.glitch_rad = float(glitch_rad)
        self.onset_tolerance_s = float(onset_tolerance_s)
        if not self.onset_tolerance_s > 0.0:
            raise ValueError(f"GeometryJudge onset_tolerance_s must be > 0 s, got "
                             f"{onset_tolerance_s!r}")
        #: Samples the last `contacts` call left out as reading glitches.
        self.glitches = 0

    @staticmethod
    def for_station(station) -> "GeometryJudge":
        """The judge for a station's plant (the hardware mirror, or the simulated robot)."""
        s = station.scenario
        return GeometryJudge(station.plant_robot, opponent=s.opponent, camera_pose=s.camera_pose,
                             motion=s.opponent_motion)

    def _set_pose(self, q_plant, time_s: float) -> None:
        """The arm at plant positions `q_plant`, a moving opponent where its motion has it at
        `time_s` [s]."""
        self._plant.SetPositions(self._plant_context, self._models.arm,
                                 np.asarray(q_plant, float)[:NUM_JOINTS])
        if self._motion is not None:
            self._plant.SetPositions(self._plant_context, self._models.opponent,
                                     self._motion.value(float(time_s)).ravel())

    def pair_distance(self, q_plant, a, b, time_s: float = 0.0) -> float:
        """Signed distance [m] between geometries `a` and `b` with the arm at `q_plant` (and a
        moving opponent at `time_s`)."""
        self._set_pose(q_plant, time_s)
        query = self._scene_graph.get_query_output_port().Eval(self._sg_context)
        return float(query.ComputeSignedDistancePairClosestPoints(a, b).distance)

    def onset(self, t0: float, q0, t1: float, q1, a, b) -> float:
        """When pair (a, b), apart at (t0, q0) and touching at (t1, q1), first touches on
        the straight line between the two postures (and times, for a moving opponent) [s]
        (to onset_tolerance_s); t1 when it touched at t0 already."""
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        if self.pair_distance(q0, a, b, t0) <= self.touch_m:
            return t1
        lo, hi = 0.0, 1.0       # apart at lo, touching at hi (fractions of the step)
        while (hi - lo) * (t1 - t0) > self.onset_tolerance_s:
            mid = 0.5 * (lo + hi)
            if self.pair_distance(q0 + mid * (q1 - q0), a, b, t0 + mid * (t1 - t0)) \
                    <= self.touch_m:
                hi = mid
            else:
                lo = mid
        return t0 + hi * (t1 - t0)

    def touching(self, q_plant, time_s: float = 0.0) -> list[tuple]:
        """(arm id, other id, signed distance, point on the arm part in W) of every pair at or
        below touch_m with the arm at plant positions `q_plant` (servo angles + offsets) and a
        moving opponent where its motion has it at `time_s` [s]."""
        self._set_pose(q_plant, time_s)
        query = self._scene_graph.get_query_output_port().Eval(self._sg_context)
        arm = self._parts.arm
        out = []
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(self.touch_m):
            a, b, p_ACa = pair.id_A, pair.id_B, pair.p_ACa
            if a not in arm and b not in arm:
                continue
            if b in arm and (a not in arm or b.get_value() < a.get_value()):
                a, b, p_ACa = b, a, pair.p_BCb
            out.append((a, b, float(pair.distance), query.GetPoseInWorld(a) @ p_ACa))
        return out

    def glitch_mask(self, q_plant) -> np.ndarray:
        """(N,) True where a sample of `q_plant` (N, >= 5) is a reading glitch."""
        q = np.asarray(q_plant, float)[:, :NUM_JOINTS]
        glitch = np.zeros(len(q), dtype=bool)
        if len(q) >= 3:
            out = np.abs(q[1:-1] - q[:-2]).max(axis=1) > self.glitch_rad
            back = np.abs(q[1:-1] - q[2:]).max(axis=1) > self.glitch_rad
            still = np.abs(q[2:] - q[:-2]).max(axis=1) <= self.glitch_rad
            glitch[1:-1] = out & back & still
        return glitch

    def contacts(self, times_s, q_plant) -> list[Contact]:
        """The contact episodes over a motion: `q_plant` (N, >= 5) at `times_s` (N,); each
        begins when its pair first touched between its first sample and the one before
        (:meth:`onset`), its distance, point and tip distance as first seen."""
        last: dict = {}
        out = []
        glitch = self.glitch_mask(q_plant)
        self.glitches = int(glitch.sum())
        before = None          # the previous kept sample (t, q)
        for t, q in zip(np.asarray(times_s, float)[~glitch], np.asarray(q_plant, float)[~glitch]):
            found = self.touching(q, t)
            started = []
            if found:
                X_WS = self._plant.EvalBodyPoseInWorld(self._plant_context, self._shinai)
                for a, b, distance, p_W in found:
                    previous = last.get((a, b), -np.inf)
                    last[(a, b)] = t
                    if t - previous <= self.rejoin_s:
                        continue      # the same episode goes on
                    part = self._parts.names[a][1]
                    other_model, other_part = self._parts.names[b]
                    started.append((a, b, Contact(
                        float(t), part, other_model, other_part, distance,
                        np.asarray(p_W, float), self._parts.tip_distance_m(part, p_W, X_WS))))
            for a, b, contact in started:
                if before is not None:
                    contact.time_s = self.onset(before[0], before[1], t, q, a, b)
                out.append(contact)
            before = (t, q)
        out.sort(key=lambda c: c.time_s)
        return out

    def judge(self, times_s, q_plant, strikes) -> list[StrikeOutcome]:
        """One verdict per (technique, start_s, end_s) in `strikes`, from the contacts that
        started in [start_s, end_s)."""
        contacts = self.contacts(times_s, q_plant)
        return [classify_strike(stopped_at_first_touch(contacts_between(contacts, t0, t1)),
                                technique)
                for technique, t0, t1 in strikes]
