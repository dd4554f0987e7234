"""What the RefereeSystem keeps: its mode, the clock and score, every command and halt."""

import copy
import math
from dataclasses import dataclass, field

from shunjun_drake.match.clock import MatchClock
from shunjun_drake.match.halt import PathMove
from shunjun_drake.planning.strike import StrikeRequest


@dataclass
class CommandRecord:
    time_s: float
    command: str
    source: str
    accepted: bool
    note: str = ""
    mode: str = ""            # the mode after it
    wall_s: float = math.nan  # time.monotonic() when it was handled (the bus log's clock) [s]


@dataclass
class HaltRecord:
    """One 待て (or relax / 止め's stop): when it came and when the command stopped changing."""
    command_s: float
    stopped_s: float = math.nan
    during_move: bool = False
    free_s: float = math.nan      # when the free output went to 1 (if asked) [s]
    brake_s: float = math.nan     # the servos' predicted time to rest on the brake command [s]
    fallback: bool = False        # the one brake command failed its check: stepwise stop


@dataclass
class RefereeStatus:
    mode: str = "waiting"
    hold_q: list = field(default_factory=list)
    move: PathMove | None = None
    move_start_s: float = math.nan
    then: str = ""                      # the mode after the move
    free: bool = False
    fault: str = ""
    last_plan: tuple = ()               # (plan, start_s, contact_s, target) being followed now
    held: tuple = ()                    # (path, tau, home tau) where the arm rests on a path
    clock: MatchClock = field(default_factory=MatchClock)
    commands: list = field(default_factory=list)
    halts: list = field(default_factory=list)
    requests: list = field(default_factory=list)     # operator requests for the app
    debug: StrikeRequest = field(default_factory=lambda: StrikeRequest(request_id=0))
    debug_from: str = ""                # the mode a debug strike returns to
    debug_s: float = math.nan           # when it was asked [s]
    debug_started: bool = False
    ended_by: str = ""                  # what ended the match: "止め", "us reached 2 points", ...

    def __deepcopy__(self, memo):
        """Moves and plans are never changed once made: share them (Drake copies the state
        at every update)."""
        new = copy.copy(self)
        new.hold_q, new.commands, new.halts = list(self.hold_q), list(self.commands), \
            [copy.copy(h) for h in self.halts]
        new.requests, new.clock = list(self.requests), copy.deepcopy(self.clock, memo)
        return new
