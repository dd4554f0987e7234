"""Match strategy under the ROBO-剣 timing rules (robo-ken-rules.md section 3).

* The same technique may not repeat within `same_technique_gap_s` (3 s).
* At most `max_combo` (3) attacks in a row with different techniques, then no
  attack for `combo_rest_s` (3 s). Attacks belong to one combination while
  each follows the previous one by less than `combo_rest_s`.

Shunjun's strategy: a = the techniques allowed now, b = the targets seen;
strike a random one of a ∩ b, record what and when, return to chudan. The
rules are pure functions here so they can be tested without a diagram.
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError
from .hits import TECHNIQUE_TARGET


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


def choose_strike(history: list[Attack], now_s: float, seen: dict, rules: MatchRules,
                  rng: np.random.Generator):
    """(technique, target kind) picked at random from allowed ∩ seen, or None.

    `seen` maps a target kind ("men", "kote", "do") to anything (its position).
    """
    options = [t for t in allowed_techniques(history, now_s, rules)
               if TECHNIQUE_TARGET[t] in seen]
    if not options:
        return None
    technique = options[int(rng.integers(len(options)))]
    return technique, TECHNIQUE_TARGET[technique]
