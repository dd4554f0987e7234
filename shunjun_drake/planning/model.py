"""The planner's world model: a MultibodyPlant of the controller's arm, our stand and camera,
and (when known) the opponent, with one collision-filtered context per target.

The plant is built from the *controller's* RobotParams, so its joints are the
controller's true angles (servo angle + the controller's offsets). Each
target (men, do, kote) gets a diagram context whose SceneGraph collision
filter lets the shinai's valid part touch that target -- and nothing else is
let off: the shaft, tsuba and the rest of the arm still must keep clear of it,
as must everything of the arm from the opponent's non-target parts, our stand,
the camera and the floor. A measured opponent's targets have obstacle twins
(scene/measured.py ``<kind>_margin``: grown by the measuring margin), obstacles
in every context but their own target's.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, CollisionFilterDeclaration, Cylinder, GeometrySet, Role, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from shunjun_drake import scene
from shunjun_drake.geometry import HiddenSticks
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.planning.broad_phase import box_half_extents, path_pairs
from shunjun_drake.robot import NUM_JOINTS, RobotParams
from shunjun_drake.rules import TARGET_KINDS
from shunjun_drake.scene.measured import MARGIN_SUFFIX
from shunjun_drake.scene.placement import CameraPose, add_scene
from shunjun_drake.scene.profile import OpponentProfile

log = logging.getLogger(__name__)

#: The targets a context can be filtered for; None is "touch nothing".
TARGET_NAMES = TARGET_KINDS
#: Second part of the key of a context without the opponent model's obstacles (`seen_key`).
SEEN = "seen"
#: The planning plant's frame on the world the opponent is welded to: its pose, a
#: parameter of each context, is the opponent's placement (`PlanningModel.moved`).
OPPONENT_FRAME = "opponent_placement"

#: Added to every arm geometry's bounding sphere radius and box half extents, so the
#: bounds hold through rounding [m].
BOUND_PADDING_M = 1e-4
#: The geometry centres must agree with the forward kinematics to this [m].
CENTRE_AGREEMENT_M = 1e-9
#: The centres are re-checked at the posture this fraction of the way from the lower
#: to the upper joint limits (they are found at the middle).
RECHECK_FRACTION = 0.3
#: Pairs proven never nearer than this over the joint limits are not watched [m] ...
NEVER_NEAR_M = 0.01
#: ... within this many distance queries per pair (else the pair is watched).
NEVER_NEAR_MAX_QUERIES = 100
#: Random postures sampled to find the candidate pairs ...
NEVER_NEAR_SAMPLES = 64
#: ... those within this distance [m] in at least half of them.
NEVER_NEAR_CANDIDATE_M = 0.05


#: What the shinai may meet past the strike posture (PlannerOptions.follow_through_meets):
#: the whole opponent (the target stops it first), or the target alone and with the
#: valid part alone (the shaft beside it on a flat dō is a touch by the wrong part).
FOLLOW_THROUGH_MEETS = ("opponent", "target")


def follow_through_context(target: str, meets: str = "opponent") -> tuple:
    """The key of target's follow-through context (PlanningModel.plant_context): the
    shinai may meet the whole opponent (`meets` "opponent") or the target alone
    ("target")."""
    if meets not in FOLLOW_THROUGH_MEETS:
        raise ValueError(f"follow-through meets {meets!r}; valid: {FOLLOW_THROUGH_MEETS}")
    return ("follow_through", target) if meets == "opponent" else ("follow_through", target,
                                                                     "target")


@dataclass(frozen=True)
class TargetShape:
    """A target's contact geometry: a sphere, or a cylinder, box or plate along `axis_O` (in O)."""
    kind: str                 # "sphere" | "cylinder" | "box" | "plate"
    radius_m: float           # a box's half width
    length_m: float = 0.0
    axis_O: tuple = (0.0, 0.0, 1.0)


def target_shapes(member: int = 0, profile: OpponentProfile | None = None,
                  spec: scene.OpponentSpec | None = None) -> dict[str, TargetShape]:
    """The opponent's valid targets as the scene models them (the family member's, or
    `spec`'s: scene/measured.py's measured opponent), each measured one as the
    survey's ``profile`` has it (its shape and size; the axis in O the model's): the
    planner aims at the measured surface."""
    shapes = {t.kind: TargetShape(t.shape, t.radius_m, t.length_m, tuple(t.axis_O))
              for t in (spec or scene.opponent_member(member)).targets}
    for kind, tp in (profile.targets.items() if profile is not None else ()):
        if kind in shapes:
            shapes[kind] = TargetShape(tp.shape, tp.radius_m, tp.length_m,
                                       shapes[kind].axis_O)
    return shapes


#: What `PlanningModel.moved` does not share with the model it moves: its placement, its
#: contexts and what holds them or the opponent's poses.
_PER_PLACEMENT = ("opponent", "_contexts", "_unplaced", "_path_pairs", "_never_near", "_ik_programs")


class PlanningModel:
    """The plant the planner plans in, with a collision-filtered context per target.

    Args:
        robot: the controller's RobotParams (its lengths, offsets and limits).
        opponent: where the opponent is believed to stand; None leaves it out
            (then only our stand, camera and floor are obstacles).
        camera_pose: the camera mount (for its collision box).
        profile: a survey's OpponentProfile (scene/profile.py): the targets' measured
            shapes and sizes replace the model's in ``shapes`` (what the strike aims at).
        opponent_spec: the robot standing at `opponent` instead of its member (an
            OpponentSpec, e.g. scene/measured.py's model of what the camera saw).
    """

    def __init__(self, robot: RobotParams, *, opponent: scene.OpponentPlacement | None = None,
                 camera_pose: CameraPose | None = None, profile: OpponentProfile | None = None,
                 opponent_spec: scene.OpponentSpec | None = None,
                 hidden_sticks: HiddenSticks | None = None):
        robot.validate()
        self.robot = robot
        # Where a part of the opponent the camera could not see may be (in A; moved with
        # the opponent): the planner keeps its swings' risk of meeting it bounded.
        self.hidden_sticks = hidden_sticks if opponent is not None else None
        self.opponent = opponent
        self.opponent_spec = opponent_spec if opponent is not None else None
        self.camera_pose = camera_pose
        self.profile = profile
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
        self.models = add_scene(plant, robot=robot, camera_pose=camera_pose, opponent=opponent,
                                opponent_spec=self.opponent_spec,
                                opponent_frame=OPPONENT_FRAME if opponent is not None else None)
        plant.Finalize()
        self.diagram = builder.Build()
        self.plant = plant
        self.scene_graph = scene_graph
        if plant.num_positions() != NUM_JOINTS:
            raise RuntimeError(f"planning plant has {plant.num_positions()} positions, "
                               f"expected {NUM_JOINTS}")
        self.shinai_frame = plant.GetFrameByName("shinai", self.models.arm)
        self.arm_base_frame = plant.GetFrameByName("arm_base", self.models.arm)
        self.world_frame = plant.world_frame()
        self.X_WA = self.models.X_WA
        inspector = scene_graph.model_inspector()
        self.geometry_names = {}
        self.arm_geometries = set()
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            model, _, part = inspector.GetName(gid).partition("::")
            self.geometry_names[gid] = (model, part)
            if model == scene.ARM_MODEL_NAME:
                self.arm_geometries.add(gid)
        self._arm_body = {}
        for gid in self.arm_geometries:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            self._arm_body[gid] = scene.ARM_BODIES.index(body.name())
        self._shinai_valid = self._geometry(scene.ARM_MODEL_NAME, scene.SHINAI_VALID)
        self.shapes = target_shapes(opponent.member if opponent is not None else 0, profile,
                                    self.opponent_spec)
        # One context per target (plus None), each with its own collision filter; and
        # per target two for the follow-through past the strike posture
        # (`follow_through_context`): the whole shinai may meet the opponent (the target
        # stops it at its surface), or the valid part the target alone -- not the
        # opponent's other parts (a shinai pressed on past a short kote slides off it
        # into the tsuba or forearm beside it: a foul), nor the shaft the target (member
        # 26's box dō, 152 mm across: the shaft beside the valid part followed it onto
        # the face, a wrong part three times in a bout); the rest of the arm may meet
        # nothing.
        self._contexts = {}
        self._unplaced = {}         # key -> a context to clone and place at first use (moved)
        shinai = GeometrySet([g for g in self.arm_geometries
                              if plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name()
                              == scene.ARM_BODIES[-1]])
        opponent_set = GeometrySet([g for g, (m, _) in self.geometry_names.items()
                                    if m == scene.OPPONENT_MODEL_NAME])
        self._opponent_geometries = frozenset(
            g for g, (m, _) in self.geometry_names.items() if m == scene.OPPONENT_MODEL_NAME)
        for target in (None,) + (TARGET_NAMES if opponent is not None else ()):
            for through in ((None,) + FOLLOW_THROUGH_MEETS if target is not None else (None,)):
                ctx = self._new_context()
                if target is not None:
                    sg_ctx = scene_graph.GetMyMutableContextFromRoot(ctx)
                    manager = scene_graph.collision_filter_manager(sg_ctx)
                    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(
                        shinai if through == "opponent" else GeometrySet(self._shinai_valid),
                        opponent_set if through == "opponent" else
                        GeometrySet(self._geometry(scene.OPPONENT_MODEL_NAME, target))))
                    twin = self._margin_twin(target)
                    if twin is not None:    # the struck target's obstacle twin: not an obstacle
                        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(
                            GeometrySet(list(self.arm_geometries)), GeometrySet(twin)))
                key = target if through is None else follow_through_context(target, through)
                self._contexts[key] = ctx
        self._path_pairs = {}       # the path check's watched pairs, per (target, entries)
        # The path check's per-geometry bounding spheres (~2 ms of SceneGraph queries):
        # built with the model, not in its first plan. Should they disagree with the
        # forward kinematics, the check raises when it needs them.
        try:
            self.geometry_spheres()
            self.arm_self_entries()
            self.geometry_corners()
            for target in self._contexts:
                path_pairs(self, target, self.arm_self_entries())
        except RuntimeError:
            pass

    def moved(self, shift_A) -> PlanningModel:
        """This model with its opponent (every part, the targets too) translated by
        `shift_A` [m] in A: the same robot, camera, profile and opponent spec.

        A context change, not a new plant: the copy shares this model's plant, diagram
        and everything of the arm and the static obstacles (its geometry bounds, its
        own pairs, the never-near pairs), and gets, at their first use, clones of this
        model's collision-filtered contexts with the opponent's frame (OPPONENT_FRAME)
        at the new placement; the path check's pairs are this model's with the
        opponent's obstacle boxes translated by shift_A. Its IK programs are built at
        their first use (they hold its contexts).
        """
        if self.opponent is None:
            raise ValueError("this planning model has no opponent to move")
        shift_A = np.asarray(shift_A, float)
        if shift_A.shape != (3,) or not np.all(np.isfinite(shift_A)):
            raise ValueError(f"opponent shift {shift_A!r} must be 3 finite numbers [m]")
        d_W = self.X_WA.rotation().matrix() @ shift_A
        placement = dataclasses.replace(self.opponent,
                                        distance_m=self.opponent.distance_m + float(d_W[0]),
                                        lateral_m=self.opponent.lateral_m + float(d_W[1]),
                                        height_m=self.opponent.height_m + float(d_W[2]))
        new = object.__new__(PlanningModel)
        new.__dict__.update({k: v for k, v in self.__dict__.items() if k not in _PER_PLACEMENT})
        new.opponent = placement
        if self.hidden_sticks is not None:
            new.hidden_sticks = self.hidden_sticks.moved(shift_A)
        # Each context is cloned, and its opponent placed, at its first use (~2 ms each).
        new._contexts = {}
        new._unplaced = {**self._unplaced, **self._contexts}
        never_near = getattr(self, "_never_near", None)
        if never_near is not None and not any(
                self._opponent_geometries.intersection(ids) for ids in never_near):
            # No pair with the opponent was proven never near (it stands beyond the reach
            # of what at most two joints move), so none is skipped at the new placement:
            # what a fresh build finds, or (should the opponent have come within 5 cm
            # of the shoulder) a few more pairs watched.
            new._never_near = never_near
            new._path_pairs = {key: pairs.moved(self._opponent_geometries, shift_A)
                               for key, pairs in self._path_pairs.items()}
        else:       # proven again at the new placement, and the pairs listed again
            new._path_pairs = {}
        return new

    def dynamics_context(self):
        """The plant's own context (no geometry) for its dynamics at set joint angles: the
        mass matrix and Jacobians (planning/impact.py); one per plant, shared by `moved`."""
        ctx = self.__dict__.get("_dynamics_context")
        if ctx is None:
            ctx = self._dynamics_context = self.plant.CreateDefaultContext()
        return ctx

    def _new_context(self):
        """A default diagram context with the opponent at this model's placement."""
        ctx = self.diagram.CreateDefaultContext()
        self._place_opponent(ctx)
        return ctx

    @property
    def opponent_geometries(self) -> frozenset:
        """The GeometryIds of the opponent's parts (its targets too)."""
        return self._opponent_geometries

    def place_opponent_shifted(self, plant_context, shift_A) -> None:
        """Put the opponent in `plant_context` (a plant context of this model's) translated
        by shift_A [m] in A from this model's placement (zeros: back at it)."""
        X = self.opponent.X_WO()
        d_W = self.X_WA.rotation().matrix() @ np.asarray(shift_A, float)
        self.plant.GetFrameByName(OPPONENT_FRAME).SetPoseInParentFrame(
            plant_context, RigidTransform(X.rotation(), X.translation() + d_W))

    def _place_opponent(self, ctx) -> None:
        if self.opponent is not None:
            self.plant.GetFrameByName(OPPONENT_FRAME).SetPoseInParentFrame(
                self.plant.GetMyMutableContextFromRoot(ctx), self.opponent.X_WO())

    # ------------------------------------------------------------------
    def _geometry(self, model: str, part: str):
        for gid, name in self.geometry_names.items():
            if name == (model, part):
                return gid
        raise KeyError(f"no collision geometry {model}::{part} in the planning plant")

    def _margin_twin(self, target: str | None):
        """The geometry of `target`'s obstacle twin (scene/measured.py `margin_part`: the
        target grown by its measuring margin, an obstacle of the strikes at the other
        targets), or None (no opponent spec, or a model without twins)."""
        if target is None:
            return None
        name = (scene.OPPONENT_MODEL_NAME, target + MARGIN_SUFFIX)
        return next((g for g, n in self.geometry_names.items() if n == name), None)

    def root_context(self, target):
        """The diagram context whose collision filter allows `target` (None: nothing; or
        `follow_through_context(target)`); ``(target, SEEN)`` (`seen_key`): the same with
        the opponent's non-target parts filtered off too, for a swing checked against the
        obstacles the camera saw."""
        if target in self._unplaced:
            ctx = self._contexts[target] = self._unplaced.pop(target).Clone()
            self._place_opponent(ctx)
        if isinstance(target, tuple) and target[-1] == SEEN and target not in self._contexts:
            self._contexts[target] = self._seen_context(target[0])
        if target is not None and target not in self._contexts:
            if self.opponent is None:
                return self._contexts[None]
            raise KeyError(f"unknown target {target!r}; valid: {list(TARGET_NAMES)}")
        return self._contexts[target]

    def seen_key(self, target: str | None):
        """The context key of `target` with the opponent model's obstacles left out
        (they fall back to the camera's), or `target` itself without an opponent."""
        return target if self.opponent is None else (target, SEEN)

    def _seen_context(self, target: str | None):
        """A context like target's whose filter also lets the arm through the opponent
        model's non-target parts."""
        ctx = self._new_context()
        sg_ctx = self.scene_graph.GetMyMutableContextFromRoot(ctx)
        manager = self.scene_graph.collision_filter_manager(sg_ctx)
        arm = GeometrySet(list(self.arm_geometries))
        if target is not None:
            manager.Apply(CollisionFilterDeclaration().ExcludeBetween(
                GeometrySet(self._shinai_valid),
                GeometrySet(self._geometry(scene.OPPONENT_MODEL_NAME, target))))
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(arm, GeometrySet(
            [gid for gid, (m, part) in self.geometry_names.items()
             if m == scene.OPPONENT_MODEL_NAME and part not in TARGET_NAMES])))
        return ctx

    def plant_context(self, target: str | None):
        return self.plant.GetMyMutableContextFromRoot(self.root_context(target))

    # --- angle conventions ------------------------------------------------
    def to_true(self, q_servo) -> np.ndarray:
        """Servo angles -> the plant's (true) joint angles of the controller's model."""
        return np.asarray(q_servo, float) + self.robot.offsets

    def to_servo(self, q_true) -> np.ndarray:
        return np.asarray(q_true, float) - self.robot.offsets

    @property
    def lower_true(self) -> np.ndarray:
        return self.robot.lower + self.robot.offsets

    @property
    def upper_true(self) -> np.ndarray:
        return self.robot.upper + self.robot.offsets

    # --- queries -----------------------------------------------------------
    def target_centre_O_to_A(self, name: str) -> np.ndarray:
        """A target's centre in A at the model's opponent placement (needs an opponent)."""
        if self.opponent is None:
            raise ValueError("this planning model has no opponent; pass a target position")
        p_O = (self.opponent_spec or scene.opponent_member(self.opponent.member)
               ).target_centres_O()[name]
        return np.asarray(self.X_WA.inverse() @ self.opponent.X_WO() @ p_O)

    def target_axis_A(self, name: str) -> np.ndarray | None:
        """A target's axis direction in A (from the opponent's yaw), or None for a sphere."""
        shape = self.shapes[name]
        if shape.kind == "sphere":
            return None
        X_WO = (self.opponent or scene.OpponentPlacement()).X_WO()
        R_AO = self.X_WA.rotation().inverse() @ X_WO.rotation()
        return R_AO.multiply(np.asarray(shape.axis_O))

    def close_pairs(self, q_true, target: str | None, max_distance_m: float):
        """[(distance, (arm body a | None, arm body b), (id a, id b))] closer than max.

        Pairs not involving the arm are skipped; `pair_names` turns the ids into names.
        """
        ctx = self.plant_context(target)
        self.plant.SetPositions(ctx, q_true)
        query = self.plant.get_geometry_query_input_port().Eval(ctx)
        out = []
        body = self._arm_body
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance_m):
            ka, kb = body.get(pair.id_A), body.get(pair.id_B)
            if ka is None:
                if kb is None:
                    continue
                key = (None, kb)
            elif kb is None:
                key = (None, ka)
            else:
                key = (ka, kb) if ka < kb else (kb, ka)
            out.append((pair.distance, key, (pair.id_A, pair.id_B)))
        return out

    def geometry_spheres(self):
        """(index of each arm geometry id, body of each, centre in its body's frame as the
        package's forward kinematics orients it, bounding radius about that centre [m]).

        Centres come from the SceneGraph at one posture and are re-checked at another
        (to 1e-9 m), so they agree with the plant whatever the URDF's frame conventions.
        """
        if getattr(self, "_geometry_spheres", None) is None:
            inspector = self.scene_graph.model_inspector()
            gids = sorted(self.arm_geometries, key=lambda g: g.get_value())
            body = np.array([self._arm_body[g] for g in gids])
            radius = np.zeros(len(gids))
            for n, gid in enumerate(gids):
                shape = inspector.GetShape(gid)
                if isinstance(shape, Cylinder):
                    radius[n] = np.hypot(shape.length() / 2, shape.radius())
                elif isinstance(shape, Box):
                    radius[n] = 0.5 * np.linalg.norm([shape.width(), shape.depth(),
                                                      shape.height()])
                elif isinstance(shape, Sphere):
                    radius[n] = shape.radius()
                else:
                    raise TypeError(f"arm geometry {self.geometry_names[gid]} has an "
                                    f"unsupported shape {shape}")
            radius += BOUND_PADDING_M

            def centres_A(q):
                ctx = self.plant_context(None)
                self.plant.SetPositions(ctx, q)
                query = self.plant.get_geometry_query_input_port().Eval(ctx)
                X_AW = self.X_WA.inverse()
                return np.array([(X_AW @ query.GetPoseInWorld(g)).translation() for g in gids])

            def fk(q):
                p, R = forward_kinematics(q, self.robot.link_lengths_m)
                return p[body], R[body + 1]

            qa = 0.5 * (self.lower_true + self.upper_true)
            pk, Rk = fk(qa)
            centre = np.einsum("nji,nj->ni", Rk, centres_A(qa) - pk)
            qb = self.lower_true + RECHECK_FRACTION * (self.upper_true - self.lower_true)
            pk, Rk = fk(qb)
            err = np.abs(pk + np.einsum("nij,nj->ni", Rk, centre) - centres_A(qb)).max()
            if err > CENTRE_AGREEMENT_M:
                raise RuntimeError(f"arm geometry centres disagree with the forward kinematics "
                                   f"by {err:.2e} m; the FK-based path check cannot be used")
            self._geometry_spheres = ({g: n for n, g in enumerate(gids)}, body, centre, radius)
        return self._geometry_spheres

    def geometry_boxes(self):
        """(centre (G, 3), R_BG (G, 3, 3), half extents (G, 3)): each arm geometry's
        bounding box (its own box; a cylinder's or sphere's enclosing box) in its
        body's frame as the package's forward kinematics orients it [m], in the order
        of geometry_spheres()."""
        if getattr(self, "_geometry_boxes", None) is None:
            index, body, centre, _ = self.geometry_spheres()
            inspector = self.scene_graph.model_inspector()
            gids = sorted(index, key=index.get)
            q = 0.5 * (self.lower_true + self.upper_true)
            ctx = self.plant_context(None)
            self.plant.SetPositions(ctx, q)
            query = self.plant.get_geometry_query_input_port().Eval(ctx)
            _, R = forward_kinematics(q, self.robot.link_lengths_m)
            R_AW = self.X_WA.inverse().rotation().matrix()
            rot, halves = np.zeros((len(gids), 3, 3)), np.zeros((len(gids), 3))
            for n, gid in enumerate(gids):
                half = box_half_extents(inspector.GetShape(gid))
                if half is None:
                    raise TypeError(f"arm geometry {self.geometry_names[gid]} has an "
                                    f"unsupported shape {inspector.GetShape(gid)}")
                rot[n] = R[body[n] + 1].T @ R_AW @ query.GetPoseInWorld(gid).rotation().matrix()
                halves[n] = half + BOUND_PADDING_M
            self._geometry_boxes = (np.asarray(centre, float), rot, halves)
        return self._geometry_boxes

    def geometry_corners(self) -> np.ndarray:
        """corners[g, 8, 3]: the corners of arm geometry g's bounding box (geometry_boxes)
        in its body's frame [m]. A rigid motion moves a point by an affine function of
        it, so no point of the geometry moves farther than the farthest-moving corner."""
        if getattr(self, "_geometry_corners", None) is None:
            centre, rot, half = self.geometry_boxes()
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
                             float)
            self._geometry_corners = centre[:, None, :] + np.einsum(
                "gij,gcj->gci", rot, signs[None] * half[:, None])
        return self._geometry_corners

    def never_near_pairs(self, min_distance_m: float = NEVER_NEAR_M,
                         max_queries: int = NEVER_NEAR_MAX_QUERIES) -> set:
        """Pairs (id a, id b) that stay at least min_distance_m apart anywhere in the joint
        limits, so the path check need not watch them: an arm geometry and a static
        obstacle moved relative to each other by at most two joints (the shoulder and
        upper arm against our stand), or two arm geometries moved relative to each
        other by at most two joints (upper arm against forearm).

        Proven by branch and bound over those joints' box: a cell is clear when the
        distance at its centre, less how far any point of the geometry can move within
        the cell (its distance from each joint's axis times the cell's half width), is
        at least min_distance_m; else it is split, and the pair is kept (watched) when
        a centre comes nearer than min_distance_m or the query budget runs out.
        Candidates are the pairs within 5 cm in at least half of 64 sampled postures
        (every query of the check would list them; the others are cheap to watch).
        """
        if getattr(self, "_never_near", None) is None:
            index, body = self.geometry_spheres()[:2]
            corners = self.geometry_corners()
            L = np.asarray(self.robot.link_lengths_m, float)
            ctx = self.plant_context(None)
            port = self.plant.get_geometry_query_input_port()
            lo, hi = self.lower_true, self.upper_true
            rng = np.random.default_rng(0)

            def moving(ids):
                """(joints that move the pair relative to each other, the moving
                geometry's body, its corners' farthest distance from its body origin)."""
                ka = body[index[ids[0]]] if ids[0] in index else -1
                kb = body[index[ids[1]]] if ids[1] in index else -1
                low, high = min(ka, kb), max(ka, kb)
                g = ids[0] if ka == high else ids[1]
                return list(range(low + 1, high + 1)), high, float(
                    np.linalg.norm(corners[index[g]], axis=1).max())

            seen = {}
            samples = NEVER_NEAR_SAMPLES
            for q in rng.uniform(lo, hi, size=(samples, NUM_JOINTS)):
                self.plant.SetPositions(ctx, q)
                for pair in port.Eval(ctx).ComputeSignedDistancePairwiseClosestPoints(
                        NEVER_NEAR_CANDIDATE_M):
                    ids = (pair.id_A, pair.id_B)
                    if len(moving(ids)[0]) <= 2:
                        seen[ids] = seen.get(ids, 0) + 1
            # The pairs near in most postures: every query of the check would list them.
            candidates = {ids for ids, k in seen.items() if k >= samples // 2}
            safe = set()
            for ids in sorted(candidates, key=lambda x: (x[0].get_value(), x[1].get_value())):
                joints, b, c = moving(ids)
                if not joints:
                    continue
                # radius[j]: bound on a point's distance from joint j's axis (through p[j])
                radius = [float(L[j:b].sum() + c) for j in joints]
                q = 0.5 * (lo + hi)
                children = ([(-0.5,), (0.5,)] if len(joints) == 1 else
                            [(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)])
                cells = [([float(0.5 * (lo[j] + hi[j])) for j in joints],
                          [float(0.5 * (hi[j] - lo[j])) for j in joints])]
                queries, ok = 0, True
                while cells:
                    centre, half = cells.pop()
                    for j, x in zip(joints, centre):
                        q[j] = x
                    self.plant.SetPositions(ctx, q)
                    d = port.Eval(ctx).ComputeSignedDistancePairClosestPoints(*ids).distance
                    queries += 1
                    if d < min_distance_m or queries > max_queries:
                        ok = False
                        break
                    if d - sum(r * w for r, w in zip(radius, half)) < min_distance_m:
                        for sign in children:
                            cells.append(([x + k * w for x, k, w in zip(centre, sign, half)],
                                          [0.5 * w for w in half]))
                if ok:
                    safe.add(ids)
                log.debug("never-near %s: %s after %d queries", self.pair_names(ids),
                          "proven" if ok else "kept", queries)
            self._never_near = safe
        return self._never_near

    def arm_self_entries(self) -> list[tuple[int, int]]:
        """(arm body a, index g of a geometry of a higher body) for every pair of the arm's
        own geometries the collision filter lets through (the same in every context:
        the targets' filters only let the shinai touch the opponent)."""
        if getattr(self, "_arm_self_entries", None) is None:
            index, body = self.geometry_spheres()[:2]
            ctx = self.plant_context(None)
            self.plant.SetPositions(ctx, 0.5 * (self.lower_true + self.upper_true))
            query = self.plant.get_geometry_query_input_port().Eval(ctx)
            inspector = query.inspector()
            entries = set()
            gids = sorted(self.arm_geometries, key=lambda g: g.get_value())
            for n, ga in enumerate(gids):
                for gb in gids[n + 1:]:
                    if inspector.CollisionFiltered(ga, gb):
                        continue
                    ka, kb = self._arm_body[ga], self._arm_body[gb]
                    if ka == kb:
                        continue
                    entries.add((ka, index[gb]) if ka < kb else (kb, index[ga]))
            self._arm_self_entries = sorted(entries, key=lambda e: (e[1], e[0]))
        return self._arm_self_entries

    def pair_names(self, ids) -> tuple[str, str]:
        return tuple("::".join(self.geometry_names[g]) for g in ids)

    def min_distance(self, q_true, target: str | None, max_distance_m: float = 0.05):
        """(closest distance, pair names) over every unfiltered pair, capped at max_distance_m."""
        pairs = self.close_pairs(np.asarray(q_true, float), target, max_distance_m)
        if not pairs:
            return max_distance_m, None
        d, _, ids = min(pairs, key=lambda p: p[0])
        return float(d), self.pair_names(ids)
