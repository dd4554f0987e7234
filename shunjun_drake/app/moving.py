"""The bout against an opponent that moves: the tracker's wiring and its figures.

`add_tracking` puts the TargetTracker (tracking/system.py) between CameraToArm
and the frame gate, makes the planner a TrackingStrikePlanner
(planning/moving.py: it aims at the plan's own contact time, commits, or
aborts) fed by the tracks, and, when the simulated opponent moves, logs its
joints (the station's ``opponent_state``) so that `contact_errors` can compare
each strike's prediction with where the target really was at the contact.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.primitives import VectorLogSink

from shunjun_drake.planning.moving import LeadOptions, TrackingStrikePlanner
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.scene.family import opponent_member
from shunjun_drake.scene.motion import GUARD_PARTS, opponent_pose_terms
from shunjun_drake.scene.placement import X_WA
from shunjun_drake.tracking.system import TargetTracker
from shunjun_drake.tracking.tracker import TrackerOptions

#: How often the opponent's joints are logged [s].
OPPONENT_LOG_PERIOD_S = 0.01


def add_tracking(builder, station, targets_A_port, model, *, planner_options=None,
                 tracker: TrackerOptions | None = None, lead: LeadOptions | None = None,
                 uncertainty=None, waypoints=None):
    """(tracker, planner, opponent_log or None) added to `builder` (see the module docstring);
    the caller connects tracker.targets_A on to the gate and the planner's request;
    `uncertainty` (planning.probability.StrikeUncertainty) gives each plan its hit probability."""
    tracker_system = builder.AddNamedSystem("target_tracker", TargetTracker(tracker))
    builder.Connect(station.GetOutputPort("camera_frame"),
                    tracker_system.GetInputPort("camera_frame"))
    builder.Connect(targets_A_port, tracker_system.GetInputPort("targets_A"))
    planner = builder.AddNamedSystem("strike_planner", TrackingStrikePlanner(
        model, lead=lead, options=planner_options, uncertainty=uncertainty,
        waypoints=waypoints))
    builder.Connect(tracker_system.GetOutputPort("tracks"), planner.GetInputPort("tracks"))
    opponent_log = None
    if station.HasOutputPort("opponent_state"):
        opponent_log = builder.AddNamedSystem("opponent_log", VectorLogSink(
            8, publish_period=OPPONENT_LOG_PERIOD_S))
        builder.Connect(station.GetOutputPort("opponent_state"), opponent_log.get_input_port())
    return tracker_system, planner, opponent_log


def true_target_A(scenario, kind: str, q_opponent) -> np.ndarray:
    """Where target `kind` of the scenario's opponent is in A with its joints at q (4)."""
    spec = opponent_member(scenario.opponent.member)
    X_body, X_guard = opponent_pose_terms(q_opponent, spec.parts)
    part = next(p for p in spec.parts if p.name == kind)
    X = X_guard if kind in GUARD_PARTS else X_body
    return np.asarray((X_WA.inverse() @ scenario.opponent.X_WO() @ X) @ np.asarray(part.xyz))


def contact_errors(strikes, scenario, opponent_states) -> list[dict]:
    """Per planned (not aborted) strike with a lead: the prediction's error at the planned
    contact against the true target there [m], what aiming where the target truly was at
    the frame would have missed it by (``unled_error_m``), the frame-to-contact time [s] and
    how far the plan moved the model's opponent (``opponent_shift_m``, planning/moving.py).
    `opponent_states` is the opponent log's (times, (8, N)); None: it stood still."""
    if opponent_states is None:
        times, q = np.array([0.0, 1e9]), np.zeros((8, 2))
    else:
        times, q = opponent_states
    out = []
    for s in strikes:
        lead = getattr(s, "lead", None)
        if not s.planned or getattr(s, "aborted", False) or not lead:
            continue
        t, kind = lead["contact_at_s"], TECHNIQUE_TARGET[s.technique]
        truth, seen = (true_target_A(scenario, kind, [np.interp(at, times, q[i])
                                                      for i in range(4)])
                       for at in (t, lead["frame_time_s"]))
        out.append({"technique": s.technique,
                    "error_m": float(np.linalg.norm(np.asarray(lead["aim_A"]) - truth)),
                    "unled_error_m": float(np.linalg.norm(seen - truth)),
                    "frame_to_contact_s": t - lead["frame_time_s"],
                    "frame_to_plan_s": lead["planned_at_s"] - lead["frame_time_s"],
                    "iterations": lead["iterations"],
                    "opponent_shift_m": float(np.linalg.norm(
                        lead.get("opponent_shift_A", np.zeros(3)))),
                    "speed_m_s": float(np.linalg.norm(lead["velocity_A"]))})
    return out


def tracking_figures(result, scenario) -> dict:
    """The tracked bout's JSON figures: aborted strikes, and per strike made from a
    prediction its lead (contact_errors: the aim's error at the planned contact against
    the true target, when the opponent's motion was logged; the frame-to-contact time);
    their medians [mm], [ms]."""
    leads = contact_errors(result.strikes, scenario, result.opponent_states)
    errors = [e["error_m"] * 1e3 for e in leads]
    f2c = [e["frame_to_contact_s"] * 1e3 for e in leads]
    median = (lambda xs: round(float(np.median(xs)), 1) if xs else None)
    return {"aborted_strikes": sum(bool(s.aborted) for s in result.strikes),
            "led_strikes": len(leads),
            "tracker_error_mm_median": median(errors),
            "frame_to_contact_ms_median": median(f2c),
            "leads": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in e.items()}
                      for e in leads]}
