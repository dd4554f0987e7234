"""The figures of a run log (``shunjun log summary``): a pure function of what was read."""

from __future__ import annotations

import math
from collections import Counter

from shunjun_drake.runlog.reader import RunLogData

#: foxglove.Log levels counted as errors (ERROR, FATAL).
ERROR_LEVELS = (4, 5)


def _median_max(values) -> tuple:
    v = sorted(values)
    if not v:
        return None, None
    mid = len(v) // 2
    median = v[mid] if len(v) % 2 else 0.5 * (v[mid - 1] + v[mid])
    return round(median, 1), round(v[-1], 1)


def frame_to_command_ms(data: RunLogData) -> dict:
    """Each strike's way from the frame it was chosen on (/strategy/decision's frame time
    stamp) to its first servo command (/servo/first_command, hardware runs): count, median
    and max [ms] in run time, and in wall time (from when the logger first saw the frame;
    larger by the real-time lag the run dropped); None without such strikes."""
    decisions = {m.data.get("request_id"): m.data for m in data.topic("/strategy/decision")}
    run, wall = [], []
    for m in data.topic("/servo/first_command"):
        d = decisions.get(m.data.get("request_id"))
        if d is None or d.get("frame_time_s") is None:
            continue
        run.append((m.data["time_s"] - d["frame_time_s"]) * 1e3)
        if d.get("frame_wall_unix_s") is not None and m.data.get("wall_unix_s") is not None:
            wall.append((m.data["wall_unix_s"] - d["frame_wall_unix_s"]) * 1e3)
    median, top = _median_max(run)
    wall_median, wall_top = _median_max(wall)
    return {"count": len(run), "median": median, "max": top, "wall_median": wall_median,
            "wall_max": wall_top}


def summarize(data: RunLogData) -> dict:
    """Duration, frames, detections per kind, decisions, plans, strikes and outcomes, bus
    health and errors of a run log."""
    times = [m.t for m in data.messages]
    duration = (max(times) - min(times)) if times else 0.0
    info = data.first("/run/info") or {}
    kinds: Counter = Counter()
    for m in data.topic("/perception/detections"):
        kinds.update(t["kind"] for t in m.data.get("targets_C", []))
    decisions = Counter(m.data.get("technique") for m in data.topic("/strategy/decision"))
    plans = data.topic("/planning/plan")
    outcomes = Counter(m.data.get("result") for m in data.topic("/match/judgement"))
    status = data.topic("/servo/status")
    bus = {}
    if status:
        last = status[-1].data
        bus = {k: last.get(k) for k in ("backend", "mode", "transactions", "retries",
                                         "failures", "timeouts", "bad_replies", "port_errors",
                                         "rejected_commands")}
    errors = [m.data.message for m in data.topic("/log")
              if getattr(m.data, "level", 0) in ERROR_LEVELS]
    errors += [f"{m.data.get('error')}: {m.data.get('message')}"
               for m in data.topic("/run/error")]
    size_mb = data.end.file_bytes / 1e6
    return {
        "command": info.get("command", ""),
        "complete": data.end.complete,
        "log_end": data.end.describe(),
        "duration_s": round(duration, 3),
        "size_mb": round(size_mb, 3),
        "log_mb_per_minute": round(size_mb / (duration / 60.0), 2) if duration > 0 else None,
        "frames": len(data.topic("/camera/depth")),
        "detection_messages": len(data.topic("/perception/detections")),
        "detections_per_kind": dict(sorted(kinds.items())),
        "decisions": sum(decisions.values()),
        "decisions_per_technique": dict(sorted(decisions.items())),
        "plans": len(plans),
        "plans_ok": sum(1 for m in plans if m.data.get("ok")),
        "strikes": sum(outcomes.values()),
        "outcomes": dict(sorted(outcomes.items())),
        "valid_hits": outcomes.get("valid_hit", 0),
        "frame_to_command_ms": frame_to_command_ms(data),
        "bus": bus,
        "warnings": sum(1 for m in data.topic("/log") if getattr(m.data, "level", 0) == 3),
        "errors": len(errors),
        "first_errors": errors[:3],
        "topics": data.counts(),
    }


def summary_table(s: dict) -> list[str]:
    """The summary as lines of a two-column table."""
    def fmt(v):
        if isinstance(v, dict):
            return ", ".join(f"{k} {fmt(x)}" for k, x in v.items()) or "-"
        if isinstance(v, float):
            return "-" if math.isnan(v) else f"{v:g}"
        return "-" if v is None or v == "" else str(v)
    rows = [("command", s["command"]), ("log", s["log_end"]),
            ("duration [s]", s["duration_s"]), ("size [MB]", s["size_mb"]),
            ("MB per minute", s["log_mb_per_minute"]), ("frames", s["frames"]),
            ("detections", s["detections_per_kind"]),
            ("decisions", f"{s['decisions']} ({fmt(s['decisions_per_technique'])})"),
            ("plans", f"{s['plans']} ({s['plans_ok']} ok)"),
            ("strikes", f"{s['strikes']} ({fmt(s['outcomes'])})"),
            ("frame to command [ms]", s["frame_to_command_ms"]),
            ("bus", s["bus"]), ("warnings", s["warnings"]), ("errors", s["errors"])]
    rows += [("", e) for e in s["first_errors"]]
    width = max(len(r[0]) for r in rows)
    return [f"  {k.ljust(width)}  {fmt(v)}" for k, v in rows]
