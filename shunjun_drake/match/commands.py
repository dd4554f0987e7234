"""The referee's and the operator's commands, and the sources they come from.

Commands (:data:`COMMANDS`): the referee's はじめ (``hajime``), 待て (``mate``;
``mate_free``: and go free/limp), 止め (``yame``: back to chudan, then free);
the operator's ``relax`` (stop, then free all), ``estop`` (free all at once),
``clear`` (clear a fault), a debug strike of each technique at the current
target (``debug_men`` ...), ``recalibrate``, ``quit``, and the decisions the
operator enters on hardware (``point_us``, ``foul_them``, ...).

Sources, each polled by the RefereeSystem at its update with the diagram
time: :class:`ScriptSource` (a timed script, ``--referee-script FILE``, YAML
through config/), :class:`QueueSource` (what a keyboard thread or a test
pushes), :class:`MeshcatButtons` (buttons on the Meshcat page).
"""


import threading
from dataclasses import dataclass, field

from shunjun_drake.config import check, load_yaml, spec, yaml_file

#: Every command and what it does (shown on the operator's screen).
COMMANDS = {
    "hajime": "はじめ: start or resume",
    "mate": "待て: halt at once and hold",
    "mate_free": "待て and free (limp) at once",
    "yame": "止め: end: back to chudan, then free",
    "relax": "stop, then free all servos",
    "estop": "free all servos at once",
    "clear": "clear a fault",
    "debug_men": "debug strike: men at the current target",
    "debug_kote": "debug strike: kote at the current target",
    "debug_do": "debug strike: do at the current target",
    "debug_tsuki": "debug strike: tsuki at the current target",
    "recalibrate": "recalibrate (after the match is halted)",
    "point_us": "decision: a point to us",
    "point_them": "decision: a point to the opponent",
    "foul_us": "decision: a foul of ours",
    "foul_them": "decision: a foul of the opponent",
    "timeout_us": "we take our time-out",
    "quit": "safe stop and quit",
}
#: The referee's own calls (what a script may hold).
REFEREE_COMMANDS = ("hajime", "mate", "mate_free", "yame")


@dataclass
class RefereeCall:
    """One command, at diagram time `time_s`, from `source`."""
    time_s: float
    command: str
    source: str = "script"


@dataclass
class ScriptEvent:
    """One call of a referee script."""
    # Diagram time of the call [s].
    time_s: float = field(default=0.0, metadata=spec(0.0, 86400.0, "s"))
    command: str = field(default="hajime", metadata=spec(choices=tuple(COMMANDS)))


@dataclass
class RefereeScript:
    """A timed referee script (``--referee-script FILE``): the calls in time order."""
    events: list[ScriptEvent] = field(default_factory=list)

    def cross_checks(self):
        times = [e.time_s for e in self.events]
        if times != sorted(times):
            yield "events", "the calls must be in time order"

    def validate(self, source: str = "RefereeScript") -> "RefereeScript":
        return check(self, source, fix="Fix the referee script.")


def load_referee_script(path) -> RefereeScript:
    """A checked RefereeScript from a YAML file (`events: [{time_s: 1.0, command: hajime}]`)."""
    script = load_yaml(RefereeScript, yaml_file(path, "referee script"))
    return script.validate(str(path))


class ScriptSource:
    """Gives each scripted call once its time has come."""

    def __init__(self, script: RefereeScript):
        self._events = list(script.validate().events)
        self._next = 0

    def poll(self, now_s: float) -> list[RefereeCall]:
        out = []
        while self._next < len(self._events) and self._events[self._next].time_s <= now_s + 1e-9:
            e = self._events[self._next]
            out.append(RefereeCall(now_s, e.command, "script"))
            self._next += 1
        return out


class QueueSource:
    """Commands pushed from another thread (the keyboard) or a test, given at the next poll."""

    def __init__(self, name: str = "keyboard"):
        self._name = name
        self._lock = threading.Lock()
        self._items: list[str] = []

    def push(self, command: str) -> None:
        with self._lock:
            self._items.append(command)

    def poll(self, now_s: float) -> list[RefereeCall]:
        with self._lock:
            items, self._items = self._items, []
        return [RefereeCall(now_s, c, self._name) for c in items]


class MeshcatButtons:
    """One Meshcat button per command (``Meshcat.AddButton``); a click is a command."""

    def __init__(self, meshcat, commands=REFEREE_COMMANDS + ("relax", "estop", "clear")):
        self._meshcat = meshcat
        self._names = {c: f"{c}: {COMMANDS[c]}" for c in commands}
        for name in self._names.values():
            meshcat.AddButton(name)
        self._clicks = {c: 0 for c in commands}

    def poll(self, now_s: float) -> list[RefereeCall]:
        out = []
        for c, name in self._names.items():
            n = self._meshcat.GetButtonClicks(name)
            out += [RefereeCall(now_s, c, "meshcat")] * (n - self._clicks[c])
            self._clicks[c] = n
        return out

    def close(self) -> None:
        for name in self._names.values():
            self._meshcat.DeleteButton(name)
