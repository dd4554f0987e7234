"""The legal match's figures, read from what the bout logged: calls, contacts, the referee, commands.

* ``announced_before_contact_rate``: strikes whose call started before their
  contact, over the strikes that made contact (1 = every one).
* ``call_latency_ms_max``: the longest wait from a request to its call's sound.
* ``halt_latency_ms_max``: from a 待て to the servo command no longer changing
  (the stop along the path included), the longest; ``commands_after_halt``: how
  many logged command changes there were after that and before the next はじめ;
  ``halts`` and ``halts_during_move`` count those halts (止め and faults are not
  among them), all and the ones that found the arm moving.
* ``free_latency_ms_max``: from a free request (待て free, relax, e-stop) to the
  free output, the longest.
* The score: a point only for a valid hit with its technique called before the
  contact, while fighting (not after a 待て or 止め).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


def _halt_windows(referee, kinds=HALTS) -> list[tuple[float, float]]:
    """(halt time, next はじめ time or inf) of every accepted halt command of `kinds`."""
    out, halts = [], []
    for c in referee.commands:
        if c.command in kinds and c.accepted:
            halts.append(c.time_s)
        elif c.command == "hajime" and c.accepted and halts:
            out += [(h, c.time_s) for h in halts]
            halts = []
    return out + [(h, math.inf) for h in halts]


def halt_figures(referee, times: np.ndarray, commands: np.ndarray) -> dict:
    """halt_latency_ms_max and commands_after_halt from the logged command (5 x N).

    The stop is the run of changing samples that begins at the 待て; any change
    after it and before the next はじめ counts in commands_after_halt. 止め is left
    out (it goes back to chudan after its stop).
    """
    moving = np.r_[False, np.abs(np.diff(commands, axis=1)).max(axis=0) > STILL_RAD]
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    latencies, after, during, counted = [], 0, 0, set()
    for t0, t1 in _halt_windows(referee, ("mate", "mate_free", "relax", "estop")):
        if t0 in counted:
            continue
        counted.add(t0)
        inside = (times > t0) & (times < t1)
        stopped = t0
        for i in np.flatnonzero(inside):
            if not moving[i]:
                if times[i] > t0 + 1.5 * dt:
                    break
                continue
            if times[i] - stopped > 1.5 * dt:
                break
            stopped = times[i]
        latencies.append((stopped - t0) * 1e3)
        after += int((inside & moving & (times > stopped)).sum())
        during += any(h.during_move for h in referee.halts if abs(h.command_s - t0) < 1e-9)
    return {"halt_latency_ms_max": max(latencies) if latencies else math.nan,
            "halts": len(latencies), "halts_during_move": during, "commands_after_halt": after}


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
             if c.command in ("mate_free", "relax", "estop") and c.accepted]
    lat = []
    for t0 in asked:
        free = [h.free_s for h in referee.halts if h.command_s >= t0 - 1e-9
                and math.isfinite(h.free_s)]
        if free:
            lat.append((min(free) - t0) * 1e3)
    return {"free_latency_ms_max": max(lat) if lat else math.nan, "frees": len(lat)}


def judge(calls, strikes: list[StrikeEvent], referee,
          rules: ClockRules | None = None) -> MatchClock:
    """The score: a point for each valid hit called with its technique before the contact,
    landed while fighting (between a はじめ and the next 待て / 止め)."""
    clock = MatchClock(rules or ClockRules())
    windows = _halt_windows(referee)
    starts = [c.time_s for c in referee.commands if c.command == "hajime" and c.accepted]
    by_id = {c.request_id: c for c in calls}
    for s in sorted(strikes, key=lambda s: s.contact_s if math.isfinite(s.contact_s) else 1e18):
        c = by_id.get(s.request_id)
        if not (s.valid and c and c.passed_on and c.technique == s.technique
                and c.start_s < s.contact_s):
            continue
        begun = any(t <= s.contact_s for t in starts)
        halted = any(t0 <= s.contact_s < t1 for t0, t1 in windows)
        if begun and not halted:
            clock.point(s.contact_s, "us", s.technique)
    return clock
