"""The match clock and score under the ROBO-剣 rules (robo-ken-rules.md section 1): pure, no I/O.

* A match lasts `duration_s` (3 min) of running time: the clock runs between
  はじめ and 待て / 止め and stops while the match is halted.
* Best of three (三本勝負): the first side to `points_to_win` (2) points wins;
  at time-up the side ahead wins, level is a draw.
* A dropped shinai or a breakage is one foul; every `fouls_per_point` (2)
  fouls give the opponent one point.
* One time-out per side (`timeouts` = 1) of `timeout_s` (2 min); taking it
  counts as a foul.

A point is given by :meth:`MatchClock.point` (the hit judge in simulation, the
operator's key on hardware); every change is kept in ``events`` for the log.
"""


from dataclasses import dataclass, field

from shunjun_drake.config import check, spec
from shunjun_drake.errors import ConfigError
from shunjun_drake.rules import TECHNIQUES

#: The two sides: this robot and its opponent.
SIDES = ("us", "them")


@dataclass
class ClockRules:
    """How long a match lasts and how it is scored."""
    # Running time of the match [s] (3 minutes).
    duration_s: float = field(default=180.0, metadata=spec(1.0, 3600.0, "s"))
    # Points that win the match (best of three: 2).
    points_to_win: int = field(default=2, metadata=spec(1, 10))
    # Fouls that give the opponent one point.
    fouls_per_point: int = field(default=2, metadata=spec(1, 10))
    # Time-outs each side may take, and how long one lasts [s]; taking one is a foul.
    timeouts: int = field(default=1, metadata=spec(0, 10))
    timeout_s: float = field(default=120.0, metadata=spec(0.0, 3600.0, "s"))

    def validate(self, source: str = "ClockRules") -> "ClockRules":
        return check(self, source, fix="Fix it in the scenario's match rules.")


@dataclass
class ScoreEvent:
    """One change of the score or the clock, at match time `time_s` (running clock) and at
    the caller's time `at_s` (the bout's)."""
    time_s: float
    kind: str            # "start", "halt", "point", "foul", "timeout", "end"
    side: str = ""
    detail: str = ""
    at_s: float = 0.0


@dataclass
class MatchClock:
    """The running clock, points, fouls and time-outs of one match.

    All times are the caller's clock [s] (simulation time, or a monotonic wall
    clock on hardware); the match clock is the running time between them.
    """
    rules: ClockRules = field(default_factory=ClockRules)
    points: dict = field(default_factory=lambda: {s: 0 for s in SIDES})
    fouls: dict = field(default_factory=lambda: {s: 0 for s in SIDES})
    timeouts_taken: dict = field(default_factory=lambda: {s: 0 for s in SIDES})
    events: list = field(default_factory=list)
    _elapsed_s: float = 0.0
    _running_since: float | None = None
    _ended: bool = False
    _winner: str | None = None

    def __post_init__(self):
        self.rules.validate()

    # -------------------------------------------------------------- the clock
    def elapsed_s(self, now_s: float) -> float:
        """Running time so far [s], at most the match's duration."""
        run = 0.0 if self._running_since is None else max(0.0, now_s - self._running_since)
        return min(self._elapsed_s + run, self.rules.duration_s)

    def remaining_s(self, now_s: float) -> float:
        return self.rules.duration_s - self.elapsed_s(now_s)

    @property
    def running(self) -> bool:
        return self._running_since is not None

    @property
    def ended(self) -> bool:
        return self._ended

    def start(self, now_s: float) -> None:
        """はじめ: the clock runs (again). Refused once the match has ended."""
        if self._ended:
            raise ConfigError("the match has ended (止め or a decision); no はじめ after it")
        if self._running_since is None:
            self._running_since = now_s
            self._log(now_s, "start")

    def halt(self, now_s: float) -> None:
        """待て: the clock stops (a second 待て changes nothing)."""
        if self._running_since is not None:
            self._elapsed_s = self.elapsed_s(now_s)
            self._running_since = None
            self._log(now_s, "halt")

    def tick(self, now_s: float) -> bool:
        """Ends the match at time-up; True while it goes on."""
        if not self._ended and self.elapsed_s(now_s) >= self.rules.duration_s:
            self.halt(now_s)
            ahead = self._ahead()
            self._end(now_s, ahead, "time up" + (f", {ahead} ahead" if ahead else ", level"))
        return not self._ended

    def end(self, now_s: float) -> None:
        """止め: the match ends now; the side ahead wins (level: a draw)."""
        if not self._ended:
            self.halt(now_s)
            self._end(now_s, self._ahead(), "止め")

    # -------------------------------------------------------------- the score
    def point(self, now_s: float, side: str, technique: str = "", detail: str = "") -> None:
        """One point to `side` (a valid hit called with its technique)."""
        self._check_side(side)
        if technique and technique not in TECHNIQUES:
            raise ConfigError(f"unknown technique {technique!r}; valid: {list(TECHNIQUES)}")
        if self._ended:
            return
        self.points[side] += 1
        self._log(now_s, "point", side, technique or detail)
        self._check_win(now_s)

    def foul(self, now_s: float, side: str, detail: str = "") -> None:
        """One foul of `side`; every fouls_per_point-th foul is a point to the other side."""
        self._check_side(side)
        if self._ended:
            return
        self.fouls[side] += 1
        self._log(now_s, "foul", side, detail)
        if self.fouls[side] % self.rules.fouls_per_point == 0:
            other = _other(side)
            self.points[other] += 1
            self._log(now_s, "point", other, f"{self.rules.fouls_per_point} fouls of {side}")
            self._check_win(now_s)

    def timeout(self, now_s: float, side: str) -> None:
        """`side` takes its time-out: the clock stops, and it counts as a foul.

        Raises:
            ConfigError: the side has no time-out left.
        """
        self._check_side(side)
        if self.timeouts_taken[side] >= self.rules.timeouts:
            raise ConfigError(f"{side} has taken its {self.rules.timeouts} time-out(s) already")
        self.timeouts_taken[side] += 1
        self.halt(now_s)
        self._log(now_s, "timeout", side, f"{self.rules.timeout_s:g} s")
        self.foul(now_s, side, "time-out")

    @property
    def winner(self) -> str | None:
        return self._winner

    def status(self, now_s: float) -> str:
        """One line for the operator: clock, score, fouls."""
        left = round(self.remaining_s(now_s), 1)
        p, f = self.points, self.fouls
        text = (f"{int(left // 60)}:{left % 60:04.1f} {p['us']}-{p['them']} "
                f"fouls {f['us']}-{f['them']}")
        return text + (f" ended ({self._winner or 'draw'})" if self._ended else "")

    # -------------------------------------------------------------- helpers
    def _check_win(self, now_s: float) -> None:
        for side in SIDES:
            if self.points[side] >= self.rules.points_to_win:
                self.halt(now_s)
                self._end(now_s, side, f"{side} reached {self.rules.points_to_win} points")

    def _end(self, now_s: float, winner: str | None, why: str) -> None:
        self._ended, self._winner = True, winner
        self._log(now_s, "end", winner or "", why)

    def _ahead(self) -> str | None:
        us, them = self.points["us"], self.points["them"]
        return None if us == them else ("us" if us > them else "them")

    def _log(self, now_s, kind, side="", detail=""):
        self.events.append(ScoreEvent(round(self.elapsed_s(now_s), 6), kind, side, detail,
                                      round(now_s, 6)))

    @staticmethod
    def _check_side(side: str) -> None:
        if side not in SIDES:
            raise ConfigError(f"unknown side {side!r}; valid: {list(SIDES)}")


def _other(side: str) -> str:
    return SIDES[1 - SIDES.index(side)]
