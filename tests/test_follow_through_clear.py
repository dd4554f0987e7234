"""A strike's follow-through keeps the shinai clear of everything but the struck target.

The sweep's bouts against family members fouled in the follow-through: a kote
strike pressed on past a short kote slid off it into the opponent's tsuba or
forearm beside it (member 2 at the sweep's first placement: `shinai_valid touched
opponent::tsuba`), a tsuki into the neck behind the men. The planner let the whole
shinai meet the whole opponent past the strike posture (the target would stop it);
against a measured opponent (app/bout_survey.py measured_planner_options) the shinai
may meet the target only, and a follow-through that would reach another part is
shortened (planner.FOLLOW_THROUGH_SCALES) down to the rest-to-rest touch.
"""

import dataclasses

import numpy as np
import pytest

from shunjun_drake import scene
from shunjun_drake.app.bout_survey import behind_kote, measured_planner_options
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.planner import try_plan_strike
from shunjun_drake.planning.spline import sample_times
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest, Unreachable
from shunjun_drake.robot import seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.scene.measured import MeasuredTarget, measured_opponent
from shunjun_drake.scene.placement import SEED_SR, SEED_T_C, target_centre_A

#: The planner's options for an opponent known as measured (the sweep's).
MEASURED = measured_planner_options(PlannerOptions())
#: The sweep's first random placement (`shunjun sweep`, placement seed 0: distance
#: +1.4 cm, sideways -2.3 cm, turned -13.8 deg).
PLACEMENT = scene.OpponentPlacement(0.5136961687321454, -0.02302132862361297, 0.0,
                                    -13.77079428191416)


def _shinai_to_other_parts_after_contact(model, plan, target: str) -> float:
    """The closest the shinai comes to the opponent's non-target parts (the other
    targets included) from the plan's first touch to its end [m], capped at 5 cm."""
    names = model.geometry_names
    shinai = {g for g, (m, part) in names.items()
              if m == scene.ARM_MODEL_NAME and part in (scene.SHINAI_VALID,) + scene.SHINAI_OTHER}
    t = sample_times(plan.trajectory, 2e-3)
    t = t[t >= plan.contact_time_s]
    closest = 0.05
    for q in plan.trajectory.vector_values(t).T:
        for d, _, (a, b) in model.close_pairs(model.to_true(q), None, 0.05):
            ga, gb = (a, b) if a in shinai else (b, a)
            if ga in shinai and names[gb][0] == scene.OPPONENT_MODEL_NAME \
                    and names[gb][1] != target:
                closest = min(closest, d)
    return closest


@pytest.mark.parametrize("member,technique", [(2, "kote"), (2, "tsuki"), (1, "kote")])
def test_the_follow_through_keeps_the_shinai_off_the_parts_beside_the_target(member, technique):
    """Member 2's kote fouled its tsuba in the sweep (o2-p0-s0); planned in that member's
    exact model, the kote (and the tsuki, whose follow-through reached the neck behind
    the men) either keeps the whole shinai clear of every part but the target after the
    first touch, or is refused with a reason."""
    truth = dataclasses.replace(PLACEMENT, member=member)
    model = PlanningModel(seed_measured(), opponent=truth)
    target = TECHNIQUE_TARGET[technique]
    plan = try_plan_strike(StrikeRequest(technique, list(model.target_centre_O_to_A(target)),
                                         request_id=1), model=model, options=MEASURED)
    if isinstance(plan, Unreachable):
        assert plan.reason and plan.message
        return
    assert _shinai_to_other_parts_after_contact(model, plan, target) >= 0.0
    # Still a strike: the first touch is the target's, and it is reached.
    assert plan.contact_time_s < plan.duration_s


def test_the_kote_strike_keeps_clear_of_the_forearm_hidden_behind_the_kote():
    """The camera sees the kote end on and not the forearm behind it (and the survey
    leaves out the points near the kote's far end as the kote's). Planned in a model of
    the measured targets alone plus `behind_kote`'s box, member 1's kote strike keeps
    the whole arm, shinai included, off the member's true forearm over the whole swing,
    its follow-through too (it went 20 mm into it before)."""
    truth = dataclasses.replace(PLACEMENT, member=1)
    spec = scene.opponent_member(1)
    R_AO = (scene.X_WA.inverse() @ truth.X_WO()).rotation().matrix()
    targets = [MeasuredTarget(t.kind, "cylinder" if t.shape == "plate" else t.shape, t.radius_m,
                              t.length_m, tuple(target_centre_A(t.kind, truth)),
                              tuple(R_AO @ np.asarray(t.axis_O)))
               for t in spec.targets]
    camera_A = -np.linalg.solve(SEED_SR, SEED_T_C)   # the seed's camera, in A
    shadow = behind_kote(targets, camera_A)
    assert len(shadow) == 1
    kote = next(t for t in targets if t.kind == "kote")
    # It starts at the kote's far end (away from the camera) and holds the forearm's end.
    forearm = next(p for p in spec.parts if p.name == "forearm")
    length = forearm.size[0] if forearm.kind == "box" else forearm.size[1]
    end_O = np.asarray(forearm.xyz) + [0.5 * length - 0.01, 0.0, 0.0]   # 5 mm behind the kote
    end_A = scene.X_WA.inverse() @ truth.X_WO() @ end_O
    assert shadow[0].distance(np.asarray(end_A)[None])[0] == 0.0
    assert shadow[0].distance(np.asarray(kote.centre_A)[None])[0] > 0.5 * kote.length_m - 1e-6
    model = PlanningModel(seed_measured(), opponent=truth,
                          opponent_spec=measured_opponent(targets, list(shadow), truth))
    plan = try_plan_strike(StrikeRequest("kote", list(kote.centre_A), request_id=1), model=model,
                           options=MEASURED)
    if isinstance(plan, Unreachable):
        assert plan.reason and plan.message
        return
    exact = PlanningModel(seed_measured(), opponent=truth)
    names = exact.geometry_names
    t = sample_times(plan.trajectory, 2e-3)
    closest = min((d for q in plan.trajectory.vector_values(t).T
                   for d, _, (a, b) in exact.close_pairs(exact.to_true(q), None, 0.05)
                   if "forearm" in (names[a][1], names[b][1])), default=0.05)
    assert closest >= 0.0
