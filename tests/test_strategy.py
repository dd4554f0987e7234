import numpy as np
import pytest

from shunjun_drake.errors import ConfigError
from shunjun_drake.rules import Attack, MatchRules, allowed_techniques, combo_length
from shunjun_drake.strategy import choose_strike

RULES = MatchRules()


def test_no_repeat_within_three_seconds():
    history = [Attack("men", 0.0)]
    assert "men" not in allowed_techniques(history, 2.9, RULES)
    assert "men" in allowed_techniques(history, 3.0, RULES)
    assert set(allowed_techniques(history, 1.0, RULES)) == {"kote", "do"}


def test_three_in_a_row_then_three_seconds_rest():
    history = [Attack("men", 0.0), Attack("kote", 1.0), Attack("do", 2.0)]
    assert combo_length(history, RULES) == 3
    assert allowed_techniques(history, 4.9, RULES) == []
    assert set(allowed_techniques(history, 5.0, RULES)) == {"men", "kote", "do"}


def test_a_pause_ends_the_combination():
    history = [Attack("men", 0.0), Attack("kote", 4.0)]
    assert combo_length(history, RULES) == 1
    assert set(allowed_techniques(history, 5.0, RULES)) == {"men", "do"}


def test_choice_is_allowed_and_seen_and_covers_all_options():
    rng = np.random.default_rng(0)
    seen = {"men": 0, "do": 0}  # kote hidden behind the tsuba
    picks = {choose_strike([], 0.0, seen, RULES, rng)[0] for _ in range(50)}
    assert picks == {"men", "do"}
    assert choose_strike([Attack("men", 0.0), Attack("do", 0.5)], 1.0, seen, RULES, rng) is None


def test_a_whole_match_never_breaks_a_rule():
    rng = np.random.default_rng(1)
    seen = {"men": 0, "kote": 0, "do": 0}
    history, t = [], 0.0
    while t < 180.0:  # a 3-minute match, a decision every 0.25 s
        pick = choose_strike(history, t, seen, RULES, rng)
        if pick:
            history.append(Attack(pick[0], t))
        t += 0.25
    for i, a in enumerate(history):
        for b in history[:i]:
            assert not (a.technique == b.technique and a.time_s - b.time_s < 3.0)
        assert combo_length(history[:i + 1], RULES) <= 3
    assert len(history) > 40


def test_unknown_technique_is_refused():
    with pytest.raises(ConfigError, match="valid techniques"):
        MatchRules(techniques=["men", "gyaku-do"]).validate()


def test_selector_system_issues_requests_under_the_rules():
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

    from shunjun_drake.calibration.system import ArmTarget
    from shunjun_drake.strategy import StrikeSelector

    targets = [ArmTarget("men", np.array([0.0, -0.08, 0.4]), np.eye(3) * 1e-6),
               ArmTarget("do", np.array([0.0, 0.1, 0.36]), np.eye(3) * 1e-6)]
    builder = DiagramBuilder()
    selector = builder.AddSystem(StrikeSelector(seed=3))
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(targets)))
    idle = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(src.get_output_port(), selector.GetInputPort("targets_A"))
    builder.Connect(idle.get_output_port(), selector.GetInputPort("busy"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(12.0)
    ctx = selector.GetMyContextFromRoot(sim.get_context())
    history = selector.GetOutputPort("history").Eval(ctx)
    request = selector.GetOutputPort("request").Eval(ctx)
    assert request.request_id == len(history) >= 4
    assert {a.technique for a in history} == {"men", "do"}  # no kote: it is not seen
    for i, a in enumerate(history):
        for b in history[:i]:
            assert not (a.technique == b.technique and a.time_s - b.time_s < 3.0 - 1e-9)
    np.testing.assert_allclose(request.target_A,
                               targets[0].position_A if request.technique == "men"
                               else targets[1].position_A)
