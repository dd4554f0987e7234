"""Every shipped scenario builds; bad scenarios are refused with the field named; the
Station hands out its plant, models and robots on both backends."""
import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.camera.config import NoCamera
from shunjun_drake.errors import ConfigError, ModelFileError
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.resources import diagrams_dir
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.diagram import render_diagram_svg
from shunjun_drake.station.scenario import Scenario, load_scenario

CONTRACT = {"position_commanded": 5, "position_measured": 5, "state_estimated": 10}


def _needs_emulator(path: Path) -> bool:
    return "IcsServos" in path.read_text()


@pytest.mark.parametrize("path", sorted(diagrams_dir().glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    scenario = load_scenario(path)
    if not _needs_emulator(path) and "ReplayCamera" not in path.read_text():
        station = make_station(scenario)
        assert station.GetInputPort("position").size() == 5
        for name, size in CONTRACT.items():
            assert station.GetOutputPort(name).size() == size
        station.GetOutputPort("status")


def test_station_ports_are_the_servo_contract():
    station = make_station(Scenario())
    names = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert {"position_commanded", "position_measured", "state_estimated", "status",
            "query_object", "plant_state", "contacts"} <= names


def test_make_station_does_not_mutate_the_scenario():
    scenario = Scenario()
    before = repr(scenario)
    make_station(scenario)
    assert repr(scenario) == before


@pytest.mark.parametrize("text, field", [
    ("random_seed: many", "random_seed"),
    ("servos: !SimServos {time_step_s: 0.5}", "time_step_s"),
    ("servos: !Servos {}", "servos"),
    ("opponent: {distance_m: 9}", "distance_m"),
    ("initial_position_rad: [0, 0]", "initial_position_rad"),
    ("true_robot: shunjun_v9", "shunjun_v9"),
    ("oponent: {}", "oponent"),
])
def test_bad_scenarios_name_the_field(text, field):
    with pytest.raises(ConfigError, match=field):
        load_scenario(data=text)


def test_missing_scenario_file_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ModelFileError, match=r"shipped: \[.*'sim'"):
        load_scenario(tmp_path / "nope.yaml")


def test_out_of_limit_initial_position_is_refused():
    with pytest.raises(ValueError, match="outside the limits"):
        make_station(Scenario(initial_position_rad=[0, 0, 3.0, 0, 0]))


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot not installed "
                    "(.ci/run and `make setup` install it)")
def test_diagram_svg_renders(tmp_path):
    out = render_diagram_svg(Scenario(), tmp_path / "station.svg")
    text = out.read_text()
    assert text.lstrip().startswith("<?xml") or "<svg" in text[:500]
    assert "servo_interface" in text and "plant" in text


def test_ics_config_errors_show_at_load_time():
    with pytest.raises(ConfigError, match="baudrate"):
        load_scenario(data="servos: !IcsServos {baudrate: 9600}")


def test_station_applies_a_matching_calibration_and_refuses_a_foreign_one(tmp_path):
    from shunjun_drake.calibration import generate_poses
    from shunjun_drake.calibration.io import calibration_from_result, save_calibration
    from shunjun_drake.calibration.solver import solve_calibration
    from shunjun_drake.calibration.synthetic import make_synthetic
    from shunjun_drake.errors import CalibrationError
    from shunjun_drake.robot import nominal, save_robot_params
    from shunjun_drake.station.scenario import controller_robot
    poses = generate_poses(50, rng=np.random.default_rng(0), candidates=4000).q
    data = make_synthetic(poses, np.random.default_rng(1))
    result = solve_calibration(data.samples(), robot=nominal())
    path = tmp_path / "calib.yaml"
    save_calibration(calibration_from_result(result, nominal()), path)
    scenario = load_scenario(data=f"calibration: {path}")
    robot = controller_robot(scenario)
    # The calibrated controller model is the seed's robot, not the ruler's.
    np.testing.assert_allclose(robot.lengths3_m, [0.12435, 0.12345, 0.311703], atol=2e-3)
    make_station(scenario)
    # A calibration made for another robot is refused when the station loads it.
    other = nominal().replace(name="other_arm")
    other_path = tmp_path / "other.yaml"
    save_robot_params(other, other_path)
    with pytest.raises(CalibrationError, match="other_arm|nominal"):
        make_station(load_scenario(data=f"robot: {other_path}\ncalibration: {path}"))


def test_station_hands_out_its_plant_models_and_robots():
    station = make_station(Scenario())
    assert station.plant().get_name() == "plant" and not station.hardware
    assert station.plant_robot.name == "seed_measured"          # the true robot
    assert station.controller_robot.name == "nominal"
    assert station.plant().GetModelInstanceName(station.models.arm) == "shunjun_arm"
    simulator = Simulator(station)
    station.GetInputPort("position").FixValue(simulator.get_mutable_context(),
                                              np.array(station.scenario.initial_position_rad))
    simulator.AdvanceTo(0.02)
    plant_context = station.plant_context(simulator.get_context())
    # The plant's own subcontext: what the simulation runs on.
    assert plant_context is station.plant().GetMyContextFromRoot(simulator.get_context())
    station.close()  # nothing to close in simulation


def test_hardware_plant_context_mirrors_the_measured_positions():
    with IcsEmulator() as emu:
        scenario = load_scenario("real")
        scenario.camera = NoCamera()  # no RealSense connected here
        scenario.servos = dataclasses.replace(scenario.servos, port=emu.port,
                                              soft_start_ramp_s=0.0)
        station = make_station(scenario)
        assert station.hardware and station.plant_robot is station.controller_robot
        simulator = Simulator(station)
        simulator.set_target_realtime_rate(1.0)  # the emulated servos move in real time
        context = simulator.get_mutable_context()
        q_cmd = np.array(scenario.initial_position_rad)
        station.GetInputPort("position").FixValue(context, q_cmd)
        simulator.AdvanceTo(0.8)
        q = station.GetOutputPort("position_measured").Eval(context)
        plant_context = station.plant_context(context)
        arm = station.models.arm
        np.testing.assert_allclose(station.plant().GetPositions(plant_context, arm),
                                   q + station.controller_robot.offsets)
        np.testing.assert_allclose(q, q_cmd, atol=0.01)
        interface = station.GetSubsystemByName("servo_interface")
        assert interface.bus is not None
        station.close()
        assert interface.bus is None
