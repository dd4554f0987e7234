"""The legal match's figures, read from what the bout logged: calls, contacts, the referee, commands.

* ``announced_before_contact_rate``: strikes whose call started before their
  contact, over the strikes that made contact (1 = every one).
* ``call_latency_ms_max``: the longest wait from a request to its call's sound.
* ``halt_latency_ms_max``: from a 待て to the servo command no longer changing,
  i.e. to the first command equal to the hold command (the one a halt keeps: the
  last before the next はじめ or free), the longest over the halts and servos;
  ``commands_after_halt``: commands after that, before the next はじめ, that
  differ from the hold command (0: one command, then kept); ``halts`` and
  ``halts_during_move`` count those halts (止め and faults are not among them), all
  and the ones that found the arm moving; ``halt_fallbacks`` the ones whose one
  brake command failed its check (match/brake.py: stopped stepwise instead).
* ``free_latency_ms_max``: from a free request (待て free, relax, e-stop) to the
  free output, the longest.
* :func:`bus_halt_figures`: the halt and free figures read from the ICS
  emulator's byte log (ics.emulator.read_byte_log: every servo's position and
  free commands, on the monotonic clock of the referee's ``wall_s``).
* The score: a point only for a valid hit with its technique called before the
  contact, while fighting (not after a 待て or 止め).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shunjun_drake.ics.protocol import CMD_POSITION
from shunjun_drake.match.clock import ClockRules, MatchClock

#: A command is no longer changing when it moves less than this between samples [rad].
STILL_RAD = 1e-9


@dataclass
class StrikeEvent:
    """One strike as the judge saw it (bout time, s)."""
    request_id: int
    technique: str
    contact_s: float          # the first contact (NaN: none)
    valid: bool               # the hit judge's verdict: a valid hit with the valid part


HALTS = ("mate", "mate_free", "relax", "estop", "yame", "quit")


#: The halts the halt figures count (止め goes back to chudan after its stop: not one).
MATE = ("mate", "mate_free", "relax", "estop")
FREES = ("mate_free", "relax", "estop")


def _halt_windows(referee, kinds=HALTS, clock: str = "time_s") -> list[tuple[float, float]]:
    """(halt time, next はじめ time or inf) of every accepted halt command of `kinds`, on
    the commands' `clock` (``time_s``: diagram time, ``wall_s``: the monotonic clock)."""
    out, halts = [], []
    for c in referee.commands:
        if c.command in kinds and c.accepted:
            halts.append(getattr(c, clock))
        elif c.command == "hajime" and c.accepted and halts:
            out += [(h, getattr(c, clock)) for h in halts]
            halts = []
    return out + [(h, math.inf) for h in halts]


def _hold_figures(times: np.ndarray, values: np.ndarray, t0: float, t1: float,
                  same: float) -> tuple[float, int, int]:
    """(time to the hold command [s] or NaN: none sent, commands after it that differ from
    it, commands before it) of one servo's commands in (t0, t1); the hold command is the
    last one."""
    inside = np.flatnonzero((times > t0) & (times < t1))
    if not inside.size:
        return math.nan, 0, 0
    hold = values[inside[-1]]
    equal = np.abs(values[inside] - hold) <= same
    first = int(np.argmax(equal))
    return float(times[inside[first]] - t0), int((~equal[first:]).sum()), first


def halt_figures(referee, times: np.ndarray, commands: np.ndarray) -> dict:
    """The halt figures (module docstring) from the logged command (5 x N) [rad]."""
    latencies, after, during, counted = [], 0, 0, set()
    for t0, t1 in _halt_windows(referee, MATE):
        if t0 in counted:
            continue
        counted.add(t0)
        per = [_hold_figures(times, row, t0, t1, STILL_RAD) for row in commands]
        latencies.append(max((w for w, _, _ in per if math.isfinite(w)), default=0.0) * 1e3)
        after += sum(n for _, n, _ in per)
        during += any(h.during_move for h in referee.halts if abs(h.command_s - t0) < 1e-9)
    return {"halt_latency_ms_max": max(latencies) if latencies else math.nan,
            "halts": len(latencies), "halts_during_move": during, "commands_after_halt": after,
            "halt_fallbacks": sum(getattr(h, "fallback", False) for h in referee.halts)}


def bus_commands(entries) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Servo id -> (times, counts) of its position commands in a byte log's entries
    ((time, bytes) pairs); counts 0 is the free command."""
    per: dict[int, list] = {}
    for t, b in entries:
        if len(b) == 3 and (b[0] & 0xE0) == CMD_POSITION:
            per.setdefault(b[0] & 0x1F, []).append((t, (b[1] << 7) | b[2]))
    return {sid: (np.array([t for t, _ in v]), np.array([c for _, c in v], float))
            for sid, v in sorted(per.items())}


def bus_halt_figures(referee, entries) -> dict:
    """halt_latency_ms_max, commands_after_halt and free_latency_ms_max read from the
    emulator's byte log `entries` (the referee's commands on their ``wall_s``): per
    servo, its position commands after the 待て and before the next はじめ or its free
    command; the free latency from the request to the last servo's free command.
    ``commands_before_hold_max`` / ``commands_before_free_max``: the most commands a
    servo got after the 待て before its hold (free) command -- at most 1 (the servo
    interface's update in the 待て's own tick) when the first update after the referee's
    tick sends it, whatever the machine's load."""
    per = bus_commands(entries)
    latencies, after, frees, before_hold, before_free = [], 0, [], 0, 0
    for t0, t1 in sorted(set(_halt_windows(referee, MATE, "wall_s"))):
        worst, freed = 0.0, []
        asked = any(c.command in FREES and c.accepted and c.wall_s == t0
                    for c in referee.commands)
        for times, counts in per.values():
            free = np.flatnonzero((times > t0) & (times < t1) & (counts == 0))
            end = times[free[0]] if free.size else t1
            pos = counts != 0
            wait, n, first = _hold_figures(times[pos], counts[pos], t0, end, 0.0)
            worst = max(worst, wait if math.isfinite(wait) else 0.0)
            after += n
            before_hold = max(before_hold, first)
            freed.append(end - t0 if free.size else math.inf)
            if asked:
                before_free = max(before_free, int(((times > t0) & (times < end)).sum()))
        latencies.append(worst * 1e3)
        if asked:
            frees.append(max(freed) * 1e3)
    return {"halt_latency_ms_max": max(latencies) if latencies else math.nan,
            "commands_after_halt": after, "commands_before_hold_max": before_hold,
            "free_latency_ms_max": max(frees) if frees else math.nan, "frees": len(frees),
            "commands_before_free_max": before_free}


def call_figures(calls, strikes: list[StrikeEvent]) -> dict:
    by_id = {c.request_id: c for c in calls}
    touched = [s for s in strikes if math.isfinite(s.contact_s)]
    before = [s for s in touched if s.request_id in by_id
              and by_id[s.request_id].start_s < s.contact_s]
    lat = [c.latency_ms for c in calls if math.isfinite(c.latency_ms)]
    return {"announced_before_contact_rate": len(before) / len(touched) if touched else math.nan,
            "strikes_with_contact": len(touched), "calls": len(calls),
            "uncalled_strikes": sum(s.request_id not in by_id or not by_id[s.request_id].passed_on
                                    for s in strikes),
            "call_latency_ms_max": max(lat) if lat else math.nan}


def free_figures(referee) -> dict:
    asked = [c.time_s for c in referee.commands
             if c.command in FREES and c.accepted]
    lat = []
    for t0 in asked:
        free = [h.free_s for h in referee.halts if h.command_s >= t0 - 1e-9
                and math.isfinite(h.free_s)]
        if free:
            lat.append((min(free) - t0) * 1e3)
    return {"free_latency_ms_max": max(lat) if lat else math.nan, "frees": len(lat)}


def scores(strike: StrikeEvent, call, referee) -> bool:
    """True when `strike` earns a point: a valid hit, its technique called (`call`, its
    CallRecord or None) and passed on before the contact, landed while fighting (after a
    はじめ, not between a 待て / 止め and the next はじめ, by the referee's commands)."""
    if not (strike.valid and call is not None and call.passed_on
            and call.technique == strike.technique and call.start_s < strike.contact_s):
        return False
    begun = any(c.time_s <= strike.contact_s for c in referee.commands
                if c.command == "hajime" and c.accepted)
    halted = any(t0 <= strike.contact_s < t1 for t0, t1 in _halt_windows(referee))
    return begun and not halted


def judge(calls, strikes: list[StrikeEvent], referee,
          rules: ClockRules | None = None) -> MatchClock:
    """The score: a point for each valid hit called with its technique before the contact,
    landed while fighting (between a はじめ and the next 待て / 止め). The referee's はじめ
    and halts run the clock, so each point is at the match time of its hit."""
    clock = MatchClock(rules or ClockRules())
    by_id = {c.request_id: c for c in calls}
    events = [(c.time_s, 0, "start" if c.command == "hajime" else "halt", None)
              for c in referee.commands if c.accepted and c.command in ("hajime",) + HALTS]
    for s in strikes:
        if scores(s, by_id.get(s.request_id), referee):
            events.append((s.contact_s, 1, "point", s.technique))
    for t, _, kind, technique in sorted(events, key=lambda e: e[:2]):
        if kind == "point":
            clock.point(t, "us", technique)
        elif not clock.ended:
            getattr(clock, kind)(t)
    return clock
