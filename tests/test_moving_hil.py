"""The moving opponent in the loop: the mirror's opponent follows the seeded profile (the
MirrorCamera renders it, the geometry judge sees it), and `shunjun run --track` strikes it
from the tracker's prediction over the ICS emulator."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from shunjun_drake.app.hil import EmulatorProcess, with_port
from shunjun_drake.calibration.io import save_calibration
from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits_geometry import GeometryJudge
from shunjun_drake.resources import scenario_path
from shunjun_drake.robot import CHUDAN_RAD, resolve_robot
from shunjun_drake.scene.motion import OpponentMotion, motion_samples
from shunjun_drake.station import load_scenario, make_station
from tests.test_bout import true_calibration
from tests.test_hil import BUS_RETRIES, BUS_TIMEOUT_S

SWAY = OpponentMotion(profile="sway", speed_m_s=0.2, seed=1)


def test_the_real_station_refuses_to_move_its_opponent():
    """Only a simulated opponent moves by configuration: the real station's (no mirror
    camera) is refused before any port opens."""
    real = dataclasses.replace(load_scenario("real"), opponent_motion=SWAY)
    with pytest.raises(ConfigError, match="opponent moves by itself"):
        make_station(real)


def test_the_mirror_judge_sees_the_opponent_where_its_motion_has_it():
    """The same arm posture, into the men when the opponent stands where it was placed,
    misses once the advance profile took it back 6 cm and goes deeper when it came on."""
    scenario = load_scenario("hil")
    robot = resolve_robot(scenario.true_robot)
    motion = dataclasses.replace(SWAY, profile="advance")
    t, q, _ = motion_samples(motion, 5.0)
    judge = GeometryJudge(robot, opponent=scenario.opponent, camera_pose=scenario.camera_pose,
                          motion=motion)
    into_men = np.asarray(CHUDAN_RAD) + robot.offsets + [0.0, 0.0, -0.1, 0.0, 0.0]
    back, on = int(np.argmin(q[0])), int(np.argmax(q[0]))
    assert q[0, back] < -0.05 and q[0, on] > 0.005

    def men(time_s):
        return [d for a, b, d, _ in judge.touching(into_men, time_s)
                if judge._parts.names[b][1] == "men"]
    (still,) = men(0.0)
    assert men(t[back]) == []
    (deeper,) = men(t[on])
    assert deeper < still - 0.003
    # The still judge (no motion) sees the men at every time.
    fixed = GeometryJudge(robot, opponent=scenario.opponent, camera_pose=scenario.camera_pose)
    assert len(fixed.touching(into_men, t[back])) == 1


def test_the_loops_mirror_moves_its_opponent_along_the_profile(tmp_path):
    """On the real station over the emulator with a MirrorCamera and `opponent_motion`,
    the mirror's opponent (the geometry the camera renders) is where the profile puts it
    at each time, and the station exports its joints as `opponent_state`."""
    scenario = dataclasses.replace(load_scenario("hil"), opponent_motion=SWAY)
    t, q, _ = motion_samples(SWAY, 5.0)
    far = int(np.argmax(np.abs(q[1])))
    with EmulatorProcess() as emu:
        station = make_station(with_port(scenario, emu.port))
        try:
            builder = DiagramBuilder()
            builder.AddSystem(station)
            hold = builder.AddSystem(ConstantVectorSource(np.asarray(CHUDAN_RAD)))
            builder.Connect(hold.get_output_port(), station.GetInputPort("position"))
            diagram = builder.Build()
            context = diagram.CreateDefaultContext()
            plant = station.plant()
            body = plant.GetBodyByName("opponent_body", station.models.opponent)
            frame = plant.GetBodyFrameIdOrThrow(body.index())
            where = []
            for i in (0, far):
                context.SetTime(float(t[i]))
                sc = station.GetMyContextFromRoot(context)
                x = station.GetOutputPort("opponent_state").Eval(sc)
                np.testing.assert_allclose(x[:4], q[:, i], atol=1e-9)
                query = station.GetOutputPort("query_object").Eval(sc)
                where.append(query.GetPoseInWorld(frame).translation().copy())
                # plant_context places the opponent too (tools that read the mirror).
                X = plant.EvalBodyPoseInWorld(station.plant_context(context), body)
                np.testing.assert_allclose(X.translation(), where[-1], atol=1e-9)
        finally:
            station.close()
    shift_O = scenario.opponent.X_WO().rotation().inverse() @ (where[1] - where[0])
    np.testing.assert_allclose(shift_O, [0.0, q[1, far], 0.0], atol=1e-6)
    assert abs(q[1, far]) > 0.02


def test_run_track_is_for_the_closed_loop_and_opponent_speed_needs_its_profile(capsys):
    assert main(["run", "--scenario", "hil", "--motion", "home", "--track"]) == 1
    assert "--track" in capsys.readouterr().err
    assert main(["run", "--scenario", "hil", "--opponent-speed", "0.1"]) == 1
    assert "--opponent-motion" in capsys.readouterr().err


@pytest.mark.slow
def test_run_track_strikes_a_swaying_opponent_in_the_loop_from_the_prediction(tmp_path,
                                                                           capsys):
    """`shunjun run --scenario hil --track --opponent-motion sway --opponent-speed 0.1`:
    the emulator's servos, the MirrorCamera rendering the mirror's opponent as it sways,
    the tracker and the TrackingStrikePlanner. The strikes are aimed from the prediction
    (the plan iterated to its own contact time), the aim is nearer the target's true
    centre at the contact than where the target was at the frame, they land (judged on
    the mirror's moving geometry) and nothing is fouled."""
    scenario = load_scenario("hil")
    cal = save_calibration(true_calibration(scenario.robot), tmp_path / "truth.yaml")
    text = scenario_path("hil").read_text().replace('calibration: ""', f'calibration: "{cal}"')
    text = text.replace("timeout_s: 0.04", f"timeout_s: {BUS_TIMEOUT_S}").replace(
        "retries: 1", f"retries: {BUS_RETRIES}")
    yaml = tmp_path / "hil.yaml"
    yaml.write_text(text)
    code = main(["run", "--scenario", str(yaml), "--track", "--opponent-motion", "sway",
                 "--opponent-speed", "0.1", "--seed", "2", "--duration", "10"])
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, figures
    leads = figures["leads"]
    assert figures["led_strikes"] == len(leads) >= 2, figures["strike_details"]
    # A strike planned as the sway turns leads a target that is (nearly) still; the others
    # are led, their plan iterated to its own contact time. When a strike falls in the
    # sway depends on the bout's wall-clock pace (the emulator, the load).
    moving = [e for e in leads if e["speed_m_s"] > 0.02]
    assert len(moving) >= 2 and all(e["iterations"] >= 2 for e in moving), leads
    assert np.median([e["error_m"] for e in leads]) < 0.02, leads
    assert np.median([e["error_m"] for e in leads]) < \
        np.median([e["unled_error_m"] for e in leads]), leads
    assert figures["valid_hits"] >= 1 and figures["verdicts"].get("foul", 0) == 0, figures
    assert figures["rule_violations"] == 0 and figures["out_of_limit_commands"] == 0
    assert not figures["safe_stop"]
