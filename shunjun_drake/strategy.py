"""Match strategy under the ROBO-剣 timing rules (robo-ken-rules.md section 3).

* The same technique may not repeat within `same_technique_gap_s` (3 s).
* At most `max_combo` (3) attacks in a row with different techniques, then no
  attack for `combo_rest_s` (3 s). Attacks belong to one combination while
  each follows the previous one by less than `combo_rest_s`.

Shunjun's strategy: a = the techniques allowed now, b = the targets seen;
strike a random one of a ∩ b (``choice: uniform``), or the one most likely to
land (``choice: most_likely``, with a likelihood such as
planning/likelihood.py's), record what and when, return to chudan. The
rules are pure functions here so they can be tested without a diagram.
"""

import copy
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from shunjun_drake.config import YamlText, check, load_yaml, spec, yaml_file
from shunjun_drake.errors import ConfigError
from shunjun_drake.planning.strike import StrikeRequest
from shunjun_drake.rules import TECHNIQUE_TARGET, Attack, MatchRules, allowed_techniques

#: How the selector chooses among the allowed techniques whose target is seen.
CHOICES = ("uniform", "most_likely")


@dataclass
class SelectorConfig:
    """How the strike selector chooses its technique."""
    # "uniform": at random (the seed's); "most_likely": the highest probability of a
    # valid hit (planning/probability.py), ties in the rules' order.
    choice: str = field(default="uniform", metadata=spec(choices=CHOICES))

    def validate(self, source: str = "SelectorConfig") -> "SelectorConfig":
        return check(self, source, fix=f"Use one of {list(CHOICES)}.")


def load_selector_config(filename=None, *, data: str | None = None) -> SelectorConfig:
    """SelectorConfig from YAML (file or string), checked by config.load_yaml."""
    doc = yaml_file(filename, "selector config") if filename is not None else YamlText(data or "")
    return load_yaml(SelectorConfig, doc, defaults=SelectorConfig(),
                     fix=f"Fix that value in the selector config (choice: one of {list(CHOICES)}).")


@dataclass
class StrikeChoice:
    """A strike chosen and how: ``rule`` is the selector's choice ("uniform" or
    "most_likely") or "operator" (a debug strike); ``probabilities`` maps each candidate
    technique to its likelihood (most_likely only)."""
    technique: str = ""
    target_kind: str = ""
    rule: str = ""
    probabilities: dict = field(default_factory=dict)


def choose_strike(history: list[Attack], now_s: float, seen: dict, rules: MatchRules,
                  rng: np.random.Generator, *, choice: str = "uniform", likelihood=None):
    """(technique, target kind) from allowed ∩ seen, or None: at random (``uniform``),
    or the one with the highest ``likelihood(technique, seen[kind])`` (``most_likely``;
    ties go to the rules' order).

    `seen` maps a target kind ("men", "kote", "do") to anything (its position).
    """
    pick = decide_strike(history, now_s, seen, rules, rng, choice=choice, likelihood=likelihood)
    return None if pick is None else (pick.technique, pick.target_kind)


def decide_strike(history: list[Attack], now_s: float, seen: dict, rules: MatchRules,
                  rng: np.random.Generator, *, choice: str = "uniform",
                  likelihood=None) -> StrikeChoice | None:
    """choose_strike's choice as a StrikeChoice (with the candidates' likelihoods), or None."""
    if choice not in CHOICES:
        raise ConfigError(f"choice {choice!r} is not one of {list(CHOICES)}")
    if choice == "most_likely" and likelihood is None:
        raise ConfigError("choice 'most_likely' needs a likelihood(technique, target)")
    options = [t for t in allowed_techniques(history, now_s, rules)
               if TECHNIQUE_TARGET[t] in seen]
    if not options:
        return None
    scores = {}
    if choice == "most_likely":
        scores = {t: float(likelihood(t, seen[TECHNIQUE_TARGET[t]])) for t in options}
        technique = options[int(np.argmax(list(scores.values())))]
    else:
        technique = options[int(rng.integers(len(options)))]
    return StrikeChoice(technique, TECHNIQUE_TARGET[technique], choice, scores)


class StrikeSelector(LeafSystem):
    """Chooses the next strike under the rules, from the targets seen, when the arm is idle.

    .. pydrake_system::

        name: StrikeSelector
        input_ports:
        - targets_A
        - busy
        - enable
        - debug
        output_ports:
        - request
        - history
        - choice

    ``targets_A``: list of ArmTarget (CameraToArm's output). ``busy``: the
    planner's busy flag (1 while a strike runs). ``request``: a StrikeRequest
    whose ``request_id`` grows by one per new strike (the planner starts a
    plan on a new id). ``history``: the list of Attack made so far. ``choice``: the
    StrikeChoice of the current request (how it was chosen; empty before the first). Every
    `period_s` (first at `offset_s`) while idle, after `rest_s` back in chudan, it picks
    among the allowed techniques whose target is seen (by its config's choice); nothing
    while busy.
    ``enable`` (optional, 1): 0 holds every choice (the referee's 待て); unconnected
    is enabled. ``debug`` (optional): a StrikeRequest from the operator; a new
    ``request_id`` strikes its technique at once at the target seen now (whatever
    ``enable`` says and the rules' gaps; it is recorded as an attack all the same).
    """

    def __init__(self, rules: MatchRules | None = None, *, seed: int = 0,
                 period_s: float = 0.1, rest_s: float = 0.2, start_s: float = 0.0,
                 offset_s: float = 0.0, config: SelectorConfig | None = None,
                 likelihood=None):
        super().__init__()
        self._rules = (rules or MatchRules()).validate()
        self._config = (config or SelectorConfig()).validate()
        if self._config.choice == "most_likely" and likelihood is None:
            raise ConfigError("StrikeSelector: choice 'most_likely' needs a "
                              "likelihood(technique, target) (planning/likelihood.py)")
        self._likelihood = likelihood
        self._seed = seed
        self._rest_s = rest_s
        self._start_s = start_s
        self._targets = self.DeclareAbstractInputPort("targets_A", AbstractValue.Make([]))
        self._busy = self.DeclareVectorInputPort("busy", 1)
        self._enable = self.DeclareVectorInputPort("enable", 1)
        self._debug = self.DeclareAbstractInputPort("debug", AbstractValue.Make(StrikeRequest()))
        # State: (request, history, time the arm was last seen busy, rng).
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            _SelectorState(StrikeRequest(request_id=0), [], -math.inf,
                           np.random.default_rng(seed))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        self.DeclareAbstractOutputPort(
            "request", lambda: AbstractValue.Make(StrikeRequest(request_id=0)),
            self._calc_request, prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareAbstractOutputPort(
            "history", lambda: AbstractValue.Make([]), self._calc_history,
            prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareAbstractOutputPort(
            "choice", lambda: AbstractValue.Make(StrikeChoice()), self._calc_choice,
            prerequisites_of_calc={self.all_state_ticket()})

    @property
    def rules(self) -> MatchRules:
        return self._rules

    def _update(self, context, state):
        now = context.get_time()
        s = context.get_abstract_state(int(self._state)).get_value()
        busy = self._busy.HasValue(context) and self._busy.Eval(context)[0] > 0.5
        if busy:
            if s.last_busy_s < now:
                state.get_mutable_abstract_state(int(self._state)).set_value(
                    dataclasses.replace(s, last_busy_s=now))
            return EventStatus.Succeeded()
        targets = self._targets.Eval(context) if self._targets.HasValue(context) else []
        seen = {t.kind: t for t in targets}
        rng = copy.deepcopy(s.rng)
        debug = self._debug.Eval(context) if self._debug.HasValue(context) else None
        if debug is not None and debug.request_id > s.debug_seen:
            kind = TECHNIQUE_TARGET.get(debug.technique)
            if kind not in seen:                      # its target is not seen: dropped
                state.get_mutable_abstract_state(int(self._state)).set_value(
                    dataclasses.replace(s, debug_seen=debug.request_id))
                return EventStatus.Succeeded()
            pick = StrikeChoice(debug.technique, kind, "operator")
        else:
            enabled = not self._enable.HasValue(context) or self._enable.Eval(context)[0] > 0.5
            if not enabled or now < self._start_s or now - s.last_busy_s < self._rest_s:
                return EventStatus.DidNothing()
            pick = decide_strike(s.history, now, seen, self._rules, rng,
                                 choice=self._config.choice, likelihood=self._likelihood)
            if pick is None:
                return EventStatus.DidNothing()
        technique, kind = pick.technique, pick.target_kind
        cov = getattr(seen[kind], "covariance_A", None)
        request = StrikeRequest(technique=technique,
                                target_A=[float(v) for v in seen[kind].position_A],
                                request_id=s.request.request_id + 1,
                                covariance_A=[] if cov is None else np.asarray(cov).tolist())
        # Count the arm busy from now, so the next choice waits for this strike.
        state.get_mutable_abstract_state(int(self._state)).set_value(
            _SelectorState(request, s.history + [Attack(technique, now)], now, rng,
                           debug.request_id if debug is not None else s.debug_seen, pick))
        return EventStatus.Succeeded()

    def _calc_request(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().request)

    def _calc_history(self, context, output):
        output.set_value(list(context.get_abstract_state(int(self._state)).get_value().history))

    def _calc_choice(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().choice)


@dataclass
class _SelectorState:
    request: object
    history: list
    last_busy_s: float
    rng: np.random.Generator
    debug_seen: int = 0
    choice: StrikeChoice = field(default_factory=StrikeChoice)
