import numpy as np
import pytest

from shunjun_drake.errors import ConfigError
from shunjun_drake.strategy import (Attack, MatchRules, allowed_techniques, choose_strike,
                                    combo_length)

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
