"""The ROBO-剣 vocabulary and timing rules (robo-ken-rules.md), shared by every layer.

Targets are coloured parts of the opponent (red men, yellow kote, blue do);
techniques are what is called and struck (tsuki scores on the men, with the
tip). The timing rules (section 3) are pure functions of the attack history:

* the same technique may not repeat within `same_technique_gap_s` (3 s);
* at most `max_combo` (3) attacks in a row with different techniques, then no
  attack for `combo_rest_s` (3 s). Attacks belong to one combination while
  each follows the previous one by less than `combo_rest_s`.
"""

from dataclasses import dataclass, field

from shunjun_drake.errors import ConfigError

#: The opponent's valid targets, by colour: men red, kote yellow, do blue.
TARGET_KINDS = ("men", "kote", "do")
#: Techniques and the target each one scores on.
TECHNIQUE_TARGET = {"men": "men", "kote": "kote", "do": "do", "tsuki": "men"}
#: The techniques, in a fixed order.
TECHNIQUES = tuple(sorted(TECHNIQUE_TARGET))
#: Tsuki must land with the tip: the contact point within this of the tip [m].
TSUKI_TIP_TOLERANCE_M = 0.02


@dataclass
class MatchRules:
    """The timing rules and which techniques the robot uses."""
    # No repeat of a technique within this time [s].
    same_technique_gap_s: float = 3.0
    # Longest combination of attacks in a row.
    max_combo: int = 3
    # Rest after a full combination; also the gap that ends a combination [s].
    combo_rest_s: float = 3.0
    # Techniques to choose from (Shunjun's set had no tsuki).
    techniques: list[str] = field(default_factory=lambda: ["men", "kote", "do"])

    def validate(self) -> "MatchRules":
        bad = [t for t in self.techniques if t not in TECHNIQUE_TARGET]
        if bad or not self.techniques:
            raise ConfigError(f"MatchRules.techniques {self.techniques} has unknown entries {bad}; "
                              f"valid techniques: {sorted(TECHNIQUE_TARGET)}")
        if self.max_combo < 1 or self.same_technique_gap_s < 0 or self.combo_rest_s < 0:
            raise ConfigError("MatchRules: max_combo must be >= 1 and the gaps >= 0 s")
        return self


@dataclass
class Attack:
    """One attack: what and when (match time, s)."""
    technique: str
    time_s: float


def combo_length(history: list[Attack], rules: MatchRules) -> int:
    """How many attacks the current combination holds (0 after a rest)."""
    n = 0
    for later, earlier in zip(reversed(history), list(reversed(history))[1:] + [None]):
        n += 1
        if earlier is None or later.time_s - earlier.time_s >= rules.combo_rest_s:
            break
    return n


def allowed_techniques(history: list[Attack], now_s: float, rules: MatchRules) -> list[str]:
    """The techniques the rules allow at `now_s`, in the rules' order."""
    if history:
        since_last = now_s - history[-1].time_s
        if combo_length(history, rules) >= rules.max_combo and since_last < rules.combo_rest_s:
            return []
    recent = {a.technique for a in history if now_s - a.time_s < rules.same_technique_gap_s}
    return [t for t in rules.techniques if t not in recent]
