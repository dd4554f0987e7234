"""`shunjun run` drives the hardware station; here against the ICS emulator's pty.

The run paces itself in real time, but the emulated servos move in its simulation
time (a SteppedClock following the run's Simulator), so how closely they follow does
not depend on how busy the machine is; real.yaml's reply margin is raised to one a
busy machine meets.
"""
import dataclasses
import json

import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator

from shunjun_drake.app import run as app_run
from shunjun_drake.cli import main
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.station.scenario import Scenario, load_scenario


@pytest.fixture
def emu(stepped_clock, monkeypatch):
    def simulator(diagram):
        sim = Simulator(diagram)
        stepped_clock.follow(sim)
        return sim
    monkeypatch.setattr(app_run, "Simulator", simulator)
    with IcsEmulator(clock=stepped_clock) as e:
        yield e


@pytest.fixture
def real_yaml(tmp_path):
    """diagrams/real.yaml with a 0.1 s reply margin (not the adapter's 0.02 s)."""
    scenario = load_scenario("real")
    scenario = dataclasses.replace(scenario,
                                   servos=dataclasses.replace(scenario.servos, timeout_s=0.1))
    path = tmp_path / "real.yaml"
    path.write_text(yaml_dump_typed(scenario, schema=Scenario))
    return path


@pytest.mark.parametrize("technique", ["men", "kote"])
def test_strike_through_the_hardware_interface_follows_the_trajectory(emu, real_yaml, capsys,
                                                                       technique):
    """The planner's strike (IK, toppra, checked) plays on the ICS bus in real time."""
    code = main(["run", "--scenario", str(real_yaml), "--port", emu.port, "--motion", technique])
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, figures
    assert figures["backend"] == "ics" and figures["mode"] == "running"
    assert figures["technique"] == technique and figures["plan_clearance_mm"] >= 1.0
    assert figures["duration_s"] > figures["plan_duration_s"] > figures["plan_contact_time_s"]
    # Every servo was driven at 100 Hz through the whole run, with no failure.
    assert min(figures["transactions"]) >= 0.9 * figures["duration_s"] * 100
    assert max(figures["failures"]) == 0 and figures["rejected_commands"] == 0
    # The emulated servos (rated speeds above the planner's limits) follow the
    # strike: every reading is within a degree of the command at some moment in
    # the last three periods (the bus's own lag: a reply reports the position
    # before the command).
    assert figures["max_error_within_delay_deg"] < 1.0
    assert figures["max_tracking_error_deg"] < 8.0
    assert figures["median_tracking_error_deg"] < 1.0
    assert figures["final_error_deg"] < 0.2


def test_run_refuses_port_with_a_sim_scenario(capsys):
    code = main(["run", "--scenario", "diagrams/sim.yaml", "--port", "/dev/null"])
    assert code == 1
    assert "IcsServos" in capsys.readouterr().err


def test_missing_port_is_a_clear_error(capsys):
    code = main(["run", "--port", "/dev/ttyUSB_does_not_exist", "--motion", "home", "--hold", "0.1"])
    err = capsys.readouterr()
    assert code != 0
    text = err.err + err.out
    assert "ttyUSB_does_not_exist" in text
