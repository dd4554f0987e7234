"""The whole robot in one diagram: camera -> detector -> calibration -> rules -> planner -> servos."""

import numpy as np
import pytest

from shunjun_drake.app.bout import BoutOptions, make_bout, play_bout
from shunjun_drake.app.match import CalibrationStep, camera_pose_from, fit_opponent, look
from shunjun_drake.calibration import PARAMETER_NAMES, Calibration, apply_calibration
from shunjun_drake.calibration.synthetic import true_parameters
from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.robot import resolve_robot
from shunjun_drake.rules import MatchRules
from shunjun_drake.station.scenario import load_scenario


def true_calibration(robot_name: str) -> Calibration:
    """The simulation's truth as a calibration (the seed's camera map, seed_measured's arm)."""
    p = true_parameters()
    return Calibration(robot_name=robot_name, rotation_vector_rad=p.rotation_vector.tolist(),
                       translation_m=p.translation_m.tolist(), scale_y=p.scale_y,
                       scale_z=p.scale_z, upper_arm_m=float(p.lengths3_m[0]),
                       lower_arm_m=float(p.lengths3_m[1]), wrist_to_tip_m=float(p.lengths3_m[2]),
                       joint_offsets_rad=p.offsets5_rad.tolist(),
                       std={name: 0.0 for name in PARAMETER_NAMES})   # the truth is exact


def fight(techniques, seed=0):
    scenario = load_scenario("diagrams/sim_camera.yaml")
    cal = true_calibration(scenario.robot)
    robot = apply_calibration(resolve_robot(scenario.robot), cal)
    seen = look(scenario, CalibrationStep(cal, robot, 0, 0, 0, 0, 0, 0, None))
    model = PlanningModel(robot, opponent=fit_opponent(seen.targets_A),
                          camera_pose=camera_pose_from(cal))
    options = BoutOptions(seed=seed, duration_s=6.0 * len(techniques) + 3.0)
    bout = make_bout(scenario, cal, robot, model, rules=MatchRules(techniques=techniques),
                     options=options)
    return play_bout(bout, options), seen


def test_the_robot_strikes_what_its_camera_sees():
    """Closed loop, one technique: the selector picks the men from the live detection,
    the planner plans it there, and it lands on the men with the valid part."""
    result, seen = fight(["men"])
    assert [s.technique for s in result.strikes] == ["men"]
    strike = result.strikes[0]
    assert strike.planned and strike.outcome.result == "valid_hit", strike.outcome.message
    # The target came from the camera during the bout, within a few mm of the look's.
    assert np.linalg.norm(np.array(strike.target_A) - seen.targets_A["men"].position_A) < 0.005
    assert strike.start_s == pytest.approx(0.3, abs=1e-9)     # the first choice after start


@pytest.mark.slow
def test_a_closed_loop_bout_lands_every_technique():
    """Every technique struck at least once, under the rules, each a valid hit."""
    techniques = ["men", "kote", "do", "tsuki"]
    result, _ = fight(techniques, seed=1)
    assert {s.technique for s in result.strikes} == set(techniques)
    assert all(s.planned for s in result.strikes)
    assert result.valid_hits == len(result.strikes), [
        (s.technique, s.outcome.result, s.outcome.message) for s in result.strikes]
    starts = [s.start_s for s in result.strikes]
    for i, s in enumerate(result.strikes):      # no repeat within 3 s
        for t in result.strikes[:i]:
            assert not (s.technique == t.technique and s.start_s - t.start_s < 3.0 - 1e-9)
    assert starts == sorted(starts)


def test_a_bout_needs_a_camera():
    scenario = load_scenario("diagrams/sim.yaml")
    robot = resolve_robot(scenario.robot)
    with pytest.raises(ConfigError, match="SimCamera"):
        make_bout(scenario, true_calibration(scenario.robot), robot, PlanningModel(robot))
