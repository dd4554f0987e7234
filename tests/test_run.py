"""`shunjun run` drives the hardware station; here against the ICS emulator's pty."""
import json

import pytest

from shunjun_drake.cli import main
from shunjun_drake.ics.emulator import IcsEmulator


@pytest.fixture
def emu():
    with IcsEmulator() as e:
        yield e


@pytest.mark.parametrize("technique", ["men", "kote"])
def test_strike_through_the_hardware_interface_follows_the_trajectory(emu, capsys, technique):
    """The planner's strike (IK, toppra, checked) plays on the ICS bus in real time."""
    code = main(["run", "--port", emu.port, "--motion", technique])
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
    # the last three periods (the bus's own lag -- a reply reports the position
    # before the command -- plus the real-time loop's jitter; a fixed 20 ms lag
    # failed on a busy machine).
    assert figures["max_error_within_delay_deg"] < 1.0
    assert figures["max_tracking_error_deg"] < 8.0
    assert figures["median_tracking_error_deg"] < 1.0
    assert figures["final_error_deg"] < 0.2


def test_run_refuses_port_with_a_sim_scenario(capsys):
    code = main(["run", "--scenario", "diagrams/sim.yaml", "--port", "/dev/null"])
    assert code == 1
    assert "IcsServos" in capsys.readouterr().err


def test_missing_port_is_a_clear_error(capsys):
    code = main(["run", "--port", "/dev/ttyUSB_does_not_exist", "--hold", "0.1"])
    err = capsys.readouterr()
    assert code != 0
    text = err.err + err.out
    assert "ttyUSB_does_not_exist" in text
