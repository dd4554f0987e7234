"""The demo's strike judge tells a valid hit, a hit with the wrong part and a miss apart."""
import json

import pytest

from shunjun_drake.app.match import calibrate_in_sim
from shunjun_drake.cli import main
from shunjun_drake.errors import ConfigError
from shunjun_drake.hits import MAX_CONTACT_FORCE_N, classify_strike, contacts_between
from shunjun_drake.robot import resolve_robot
from shunjun_drake.station.scenario import Scenario
from tests.reference_strike import hand_planned_men, simulate_trajectory


@pytest.mark.parametrize("aim, expected", [
    ("valid", "valid_hit"),
    ("wrong_part", "wrong_part"),
    ("miss", "miss"),
])
def test_strikes_are_told_apart(aim, expected):
    scenario = Scenario()
    robot = resolve_robot(scenario.true_robot)
    traj, q_strike, t_strike = hand_planned_men(scenario, robot, aim=aim)
    run = simulate_trajectory(scenario, traj, "men")
    assert run.outcome.result == expected, run.outcome.message
    if expected == "valid_hit":
        # The contact happens around the planned strike, not on the way.
        assert abs(run.outcome.first_hit_time_s - t_strike) < 0.1
        assert all(c.other_part == "men" for c in run.outcome.contacts)
    if expected == "miss":
        assert run.outcome.contacts == []


def test_demo_calibrates_detects_and_strikes_every_target(capsys, tmp_path):
    """The main job end to end, with fewer calibration poses to keep the suite fast."""
    html = tmp_path / "demo.html"
    code = main(["demo", "--poses", "24", "--out", str(tmp_path), "--html", str(html)])
    out = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(out[-1])
    assert code == 0
    # Calibration from the ruler model (hundreds of mm off) to a few mm.
    assert figures["calibration_initial_mean_mm"] > 150
    assert figures["calibration_mean_mm"] < 5
    assert (tmp_path / "calibration.yaml").is_file()
    # Every target seen and located to within a centimetre through the calibration.
    assert figures["targets_seen"] == ["do", "kote", "men"]
    assert max(figures["target_error_mm"].values()) < 10
    # Every technique strikes its target with the valid part, nothing else touched.
    assert figures["results"] == {"men": "valid_hit", "kote": "valid_hit", "do": "valid_hit",
                                  "tsuki": "valid_hit"}
    assert figures["valid_hits"] == figures["strikes"] == 4
    # Strikes, not touches: men, kote and do land at the set 1.5 m/s, within 10 % (a thrust at
    # what the joints allow along the shinai), none harder than the breakage bound.
    details = {d["technique"]: d for d in figures["strike_details"]}
    for tech in ("men", "kote", "do"):
        assert details[tech]["tip_speed_m_s"] == pytest.approx(1.5, rel=0.1), details[tech]
    assert all(0 < d["peak_force_n"] <= MAX_CONTACT_FORCE_N for d in details.values())
    assert html.stat().st_size > 100_000  # a standalone Meshcat page


def test_two_strikes_in_one_run_are_two_contact_episodes():
    scenario = Scenario()
    robot = resolve_robot(scenario.true_robot)
    first, _, t1 = hand_planned_men(scenario, robot)
    second, _, _ = hand_planned_men(scenario, robot)
    gap = first.end_time()
    second.shiftRight(gap)
    both = first
    both.ConcatenateInTime(second)
    run = simulate_trajectory(scenario, both, "men")
    men = [c for c in run.outcome.contacts if c.other_part == "men"]
    assert len(men) == 2
    assert abs(men[1].time_s - men[0].time_s - gap) < 0.05
    for t0, t1_ in ((0.0, gap), (gap, both.end_time() + 1)):
        assert classify_strike(contacts_between(run.outcome.contacts, t0, t1_), "men").valid


def test_demo_refuses_an_earlier_runs_folder_before_any_work(tmp_path, capsys):
    """`demo --out DIR` run twice: refused at once, and told the option that helps."""
    earlier = tmp_path / "calibration_samples.jsonl"
    earlier.write_text("an earlier run's samples\n")
    assert main(["demo", "--out", str(tmp_path), "--poses", "9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--out" in err and "calibration_samples.jsonl" in err
    assert "--force" in err and "--resume" not in err
    assert earlier.read_text() == "an earlier run's samples\n"
    # Called directly, the calibration step says the same before it collects anything.
    with pytest.raises(ConfigError, match="--force"):
        calibrate_in_sim(Scenario(), tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["calibration_samples.jsonl"]
