"""The guard posture a bout starts from, clear of the opponent as measured.

Our chudan points the shinai at the opponent's throat 35 cm out; another team's
dō or men may stand within that reach (a dō standing 15 cm out of a body 45 cm
away). In such a stance our shinai rests in their target, every swing starts in
contact, and the planner rightly refuses them all. `clear_stance` takes the
waypoint set's home (chudan) when the planning model's opponent stays at least
``clearance_m`` from the arm there, else the first of `STANCES` (chudan with the
tip drawn up and back by the wrist, then by the shoulder) that does; `with_home`
makes it the waypoint set's home, from which every strike starts and to which
it returns (the bout's station starts there too).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shunjun_drake import scene
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.waypoints import WaypointSet

#: Changes of the home posture tried in turn, (joint index, servo angle change [rad]):
#: the wrist pitch raising the tip (up and back), then the shoulder doing so, then the
#: elbow drawing it back as well (a dō 15 cm out of a body 45 cm away: member 29 of the
#: family at its placement, whose dō the chudan shinai went 62 mm into, is clear of the
#: wrist raised 0.6 rad).
STANCES = (((4, 0.15),), ((4, 0.3),), ((4, 0.45),), ((0, 0.2),), ((0, 0.2), (4, 0.3)),
           ((4, 0.6),), ((2, 0.3), (4, 0.3)), ((0, 0.4), (4, 0.3)), ((0, 0.2), (4, 0.6)))
#: The opponent keeps at least this far from the arm in the guard posture [m].
STANCE_CLEARANCE_M = 0.01
#: Name of a changed home posture in the waypoint set.
STANCE_NAME = "stance"


def opponent_clearance(model: PlanningModel, q_servo) -> float:
    """The closest the opponent's geometry comes to the arm at q_servo [m] (capped at
    5 cm; 5 cm without an opponent)."""
    cap = 0.05
    pairs = model.close_pairs(model.to_true(q_servo), None, cap)
    names = model.geometry_names
    d = [p[0] for p in pairs
         if scene.OPPONENT_MODEL_NAME in (names[p[2][0]][0], names[p[2][1]][0])]
    return float(min(d, default=cap))


def clear_stance(model: PlanningModel, waypoints: WaypointSet,
                 clearance_m: float = STANCE_CLEARANCE_M) -> tuple[str, np.ndarray, float]:
    """(name, servo angles, opponent clearance [m]) of the guard posture to start from:
    the home when clear, else the first clear change of it in STANCES within the
    joint limits, else the home (the planner then says why every swing is refused)."""
    home = np.asarray(waypoints.home_posture, float)
    d = opponent_clearance(model, home)
    if d >= clearance_m or model.opponent is None:
        return waypoints.home, home, d
    robot = model.robot
    for change in STANCES:
        q = home.copy()
        for j, dq in change:
            q[j] += dq
        if np.any(q < robot.lower) or np.any(q > robot.upper):
            continue
        dq = opponent_clearance(model, q)
        if dq >= clearance_m:
            name = "+".join(f"q{j}{v:+g}" for j, v in change)
            return f"{waypoints.home}{name}", q, dq
    return waypoints.home, home, d


def with_home(waypoints: WaypointSet, q_servo) -> WaypointSet:
    """The waypoint set with q_servo as its home posture (named STANCE_NAME)."""
    postures = {**waypoints.postures, STANCE_NAME: [float(v) for v in q_servo]}
    return dataclasses.replace(waypoints, postures=postures, home=STANCE_NAME)
