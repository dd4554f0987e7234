"""A planner-free men strike for the tests and the sim benchmark (benchmarks/sim.py).

The first demo's hand-computed men strike: chudan -> front wind-up -> men ->
home, the strike posture by a small least-squares IK on the seed's kinematics,
rest-to-rest cubic segments timed to the joint limits. It exercises the station
and the strike judge without the strike planner; `simulate_trajectory` plays a
trajectory on the station and judges the strike.
"""

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial
from scipy.optimize import least_squares

from shunjun_drake.errors import UnreachableTargetError
from shunjun_drake.hits import StrikeOutcome, classify_strike
from shunjun_drake.kinematics import forward_kinematics
from shunjun_drake.robot import CHUDAN_RAD, RobotParams
from shunjun_drake.scene.placement import target_centre_A
from shunjun_drake.station.playback import station_playing
from shunjun_drake.station.scenario import Scenario

#: Front wind-up (servo angles, rad): upper arm raised, shinai up and back.
FRONT_WINDUP_RAD = [0.8, 0.0, 1.2, 0.0, 0.3]


def strike_posture(robot: RobotParams, point_A, direction_A, *, distance_from_tip_m: float,
                   q_guess=None) -> np.ndarray:
    """Servo angles that put the shinai point `distance_from_tip_m` back from the tip at
    `point_A` with the shinai along `direction_A` (least squares on the seed FK)."""
    point_A = np.asarray(point_A, float)
    d = np.asarray(direction_A, float) / np.linalg.norm(direction_A)
    lengths = robot.link_lengths_m

    def residual(q):
        p, R = forward_kinematics(q, lengths, robot.offsets)
        z = R[5, :, 2]
        pt = p[5] - distance_from_tip_m * z
        return np.concatenate([pt - point_A, 0.001 * (z - d)])

    best = None
    guesses = [q_guess] if q_guess is not None else []
    guesses += [FRONT_WINDUP_RAD, CHUDAN_RAD, [0.3, 0.0, 0.8, 0.0, 0.3]]
    for g in guesses:
        r = least_squares(residual, np.asarray(g, float), bounds=(robot.lower, robot.upper))
        if best is None or r.cost < best.cost:
            best = r
    err = np.linalg.norm(residual(best.x)[:3])
    if err > 1e-3:
        raise UnreachableTargetError(
            f"no posture puts the shinai point {distance_from_tip_m:.3f} m from the tip at "
            f"{np.round(point_A, 3).tolist()} m (A frame); best position error {err * 1000:.1f} mm")
    return best.x


def rest_to_rest(postures: list, robot: RobotParams, *, dwell_s=None) -> PiecewisePolynomial:
    """Cubic rest-to-rest segments through postures, each as short as the limits allow.

    A cubic from rest to rest over T peaks at 1.5 d/T in velocity and 6 d/T^2 in
    acceleration, so T = max over joints of max(1.5 d/v, sqrt(6 d/a)).
    """
    q = [np.asarray(p, float) for p in postures]
    dwell_s = dwell_s or [0.0] * len(q)
    times, knots = [0.0], [q[0]]
    for k in range(1, len(q)):
        delta = np.abs(q[k] - q[k - 1])
        T = max(float(np.max(1.5 * delta / robot.velocity_limit)),
                float(np.max(np.sqrt(6.0 * delta / robot.acceleration_limit))), 0.05)
        times.append(times[-1] + T)
        knots.append(q[k])
        if dwell_s[k] > 0:
            times.append(times[-1] + dwell_s[k])
            knots.append(q[k])
    samples = np.array(knots).T
    return PiecewisePolynomial.CubicHermite(times, samples, np.zeros_like(samples))


def hand_planned_men(scenario: Scenario, robot: RobotParams, *, aim: str = "valid"):
    """The demo's hand-computed men strike: (trajectory, strike posture, time of strike).

    aim: "valid" (middle of the valid part on the men's top, 3 mm deep),
    "wrong_part" (a point 0.125 m from the tip, behind the valid part) or "miss"
    (6 cm above the men).
    """
    men = target_centre_A("men", scenario.opponent)
    radius = 0.045
    down = np.array([0.0, 1.0, 0.0])  # A: y is down
    direction = np.array([0.0, 0.55, 0.835])  # forward and 33 degrees down
    dist_from_tip = {"valid": 0.05, "wrong_part": 0.125, "miss": 0.05}[aim]
    depth = 0.003
    point = men - down * (radius - depth)
    if aim == "miss":
        point = men - down * (radius + 0.06)
    q_strike = strike_posture(robot, point, direction, distance_from_tip_m=dist_from_tip)
    home, windup = np.array(CHUDAN_RAD), np.array(FRONT_WINDUP_RAD)
    traj = rest_to_rest([home, windup, q_strike, windup, home], robot,
                        dwell_s=[0, 0, 0.08, 0, 0])
    t_strike = float(traj.get_segment_times()[2])
    return traj, q_strike, t_strike


@dataclass
class StrikeRun:
    """One simulated strike and its verdict."""
    outcome: StrikeOutcome
    duration_s: float
    sim_wall_s: float
    max_command_error_rad: float
    figures: dict = field(default_factory=dict)


def simulate_trajectory(scenario: Scenario, trajectory: PiecewisePolynomial, technique: str, *,
                        meshcat=None, settle_s: float = 0.3) -> StrikeRun:
    """Run `trajectory` (servo angles) on the station and judge the strike."""
    diagram, station = station_playing(scenario, trajectory, meshcat=meshcat)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if meshcat is not None:
        meshcat.StartRecording()
    simulator.Initialize()
    t_end = trajectory.end_time() + settle_s
    wall = time.perf_counter()
    simulator.AdvanceTo(t_end)
    wall = time.perf_counter() - wall
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    station_ctx = station.GetMyContextFromRoot(context)
    contacts = station.GetOutputPort("contacts").Eval(station_ctx)
    q_meas = station.GetOutputPort("position_measured").Eval(station_ctx)
    err = float(np.max(np.abs(q_meas - trajectory.value(trajectory.end_time()).ravel())))
    outcome = classify_strike(list(contacts), technique)
    return StrikeRun(outcome, t_end, wall, err)
