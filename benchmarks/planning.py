"""Strike-planner benchmark: latency, IK success, time to contact against three peers.

Over a grid of opponent placements, for each technique: plan latency (IK +
timing + dense limit check + path collision check; the planning model is
built once per placement, as the station does; the IK starts from the
technique's strike at the previous placement, as the StrikePlanner starts from
its last strike), IK success rate, and the
time to the strike against
(a) the rest-to-rest per-joint bang-bang bound for the same postures
    (home -> wind-up -> strike, stopping at the wind-up; path.swing_trajectory
    is its exact reference); the plans themselves are timed by toppra (the default
    parametriser) on the "overlap", "through" or "synchronized" path geometry;
(b) the servo-native script: each posture sent as one step to the sim servos
    as they are modelled now (servos.servo_setpoint_step at the joints'
    velocity limits and SimServos.servo_acceleration_rad_s2, 4 ms steps), the
    next step sent on arrival (`contact_vs_servo_steps_ratio`: the plan's time to
    contact over the script's arrival at the strike posture, both after the servos'
    response delay, once for the streamed plan and once per step for the script;
    also per technique);
and Drake's Toppra against the toppra package on the same geometric path.
The strikes are then simulated (the StrikePlanner on the simulated station, one
per technique at each distance of the grid, centred): the shinai tip's speed at
the first contact (the plant's, from the hit monitor) against the configured
contact speed and against what the plans asked (per technique: a thrust along the
shinai gets what the joints' speed limits allow), and the peak contact force against
the hit monitor's bound.
The grid is planned in `PASSES` passes (the machine's speed drifts by up to
2x over tens of seconds; the latency median is over every pass, the medians
of each pass are reported beside it; `plan_cpu_median_ms` is the same median of the
process's CPU time per plan, which other processes on the machine inflate less than
the wall time); the other figures are deterministic and come from the first pass.
The machine's speed is measured beside the plans: a fixed workload of the kinds a
plan is made of (`reference_workload`: SNOPT solves of a small trigonometric
problem, small-array numpy, a Python loop; none of the planner's code), timed in CPU
before each placement's plans, so `plan_vs_reference_ratio` (the CPU median of the
plans over the workload's) tells a slower planner from a slow phase of the machine.
Prints one JSON line last.
"""

import json
import statistics
import sys
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.solvers import MathematicalProgram, SnoptSolver
from pydrake.symbolic import cos, sin
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from shunjun_drake import scene
from shunjun_drake.hits import MAX_CONTACT_FORCE_N, classify_strike
from shunjun_drake.planning.model import PlanningModel
from shunjun_drake.planning.path import make_path
from shunjun_drake.planning.planner import try_plan_strike, warm_up
from shunjun_drake.planning.strike import PlannerOptions, StrikeRequest, Unreachable
from shunjun_drake.planning.strike import StrikePlan as Plan
from shunjun_drake.planning.system import StrikePlanner
from shunjun_drake.planning.timing import DrakeToppraParametrizer, ToppraParametrizer
from shunjun_drake.planning.waypoints import load_waypoints
from shunjun_drake.robot import seed_measured
from shunjun_drake.rules import TECHNIQUE_TARGET
from shunjun_drake.servos import servo_setpoint_step
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.scenario import Scenario, SimServos

TECHNIQUES = ("men", "kote", "tsuki", "do")
PASSES = 3


def _reference_program():
    """A planar five-link arm's tip (0.1 m links) on a thin ring and to one side of a
    line, pulled toward a fixed posture: a small trigonometric program like the IK's."""
    prog = MathematicalProgram()
    q = prog.NewContinuousVariables(5, "q")
    x = sum(0.1 * cos(sum(q[:k + 1])) for k in range(5))
    y = sum(0.1 * sin(sum(q[:k + 1])) for k in range(5))
    prog.AddConstraint(x * x + y * y <= 0.09)
    prog.AddConstraint(x * x + y * y >= 0.0896)
    prog.AddConstraint(y - x >= 0.05)
    prog.AddQuadraticErrorCost(np.eye(5), np.full(5, 0.3), q)
    prog.AddBoundingBoxConstraint(-2.0, 2.0, q)
    return prog


_REFERENCE = _reference_program()


def reference_workload() -> float:
    """CPU time of a fixed workload of the kinds a plan is made of [ms]: two SNOPT solves
    of `_reference_program` from fixed starts, small-array numpy (a power iteration, a
    cumulative motion bound), a Python loop. It does not change with the planner."""
    rng = np.random.default_rng(0)
    solver = SnoptSolver()
    c0 = time.process_time()
    for k in range(2):
        if not solver.Solve(_REFERENCE, np.full(5, 0.1 * k), None).is_success():
            raise RuntimeError("the reference program did not solve")
    A, v = rng.standard_normal((3, 3)), rng.standard_normal(3)
    for _ in range(200):
        v = A @ v
        v /= np.linalg.norm(v)
    x = rng.standard_normal((400, 5))
    for _ in range(10):
        np.cumsum(np.abs(np.diff(np.sin(x), axis=0)), axis=0).max(axis=0)
    total = 0
    for i in range(5000):
        total += i % 7
    return (time.process_time() - c0) * 1e3


def servo_steps_time(postures, vmax, amax, dt_s: float, delay_s: float = 0.0) -> float:
    """Each posture a step command to the simulated servos; the next sent on arrival [s].
    Each step is acted on delay_s after it is sent (the servos' response delay; a
    streamed plan waits for it once)."""
    sp, rate, t = list(postures[0]), [0.0] * len(vmax), 0.0
    for target in postures[1:]:
        target = list(target)
        t += delay_s
        while sp != target or any(rate):
            sp, rate = servo_setpoint_step(target, sp, rate, list(vmax), list(amax), dt_s)
            t += dt_s
            if t > 10.0:
                raise RuntimeError("servo model did not arrive")
    return t


def simulate_strike(technique: str, placement, margin_s: float = 0.1):
    """(verdict, contacts, plan) of one strike: the StrikePlanner on the simulated station."""
    scenario = Scenario(true_robot="seed_measured", robot="seed_measured", opponent=placement)
    model = PlanningModel(seed_measured(), opponent=placement, camera_pose=scenario.camera_pose)
    C = model.target_centre_O_to_A(TECHNIQUE_TARGET[technique])
    request = StrikeRequest(technique, list(C), "", 1)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario))
    planner = builder.AddSystem(StrikePlanner(model))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(request)))
    builder.Connect(source.get_output_port(), planner.GetInputPort("request"))
    builder.Connect(planner.GetOutputPort("position"), station.GetInputPort("position"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.02)
    ctx = simulator.get_context()
    status = planner.GetOutputPort("plan_figures").Eval(planner.GetMyContextFromRoot(ctx))
    simulator.AdvanceTo(0.02 + status.plan.duration_s + margin_s)
    contacts = station.GetOutputPort("contacts").Eval(station.GetMyContextFromRoot(ctx))
    return classify_strike(list(contacts), technique), list(contacts), status.plan


def main(quick: bool = "--quick" in sys.argv) -> dict:
    robot = seed_measured()
    servo_cfg = SimServos()
    grid = [scene.OpponentPlacement(distance_m=d, lateral_m=y, height_m=h)
            for d in (0.48, 0.50, 0.52)
            for y in ((-0.02, 0.0, 0.02) if not quick else (0.0,))
            for h in ((-0.015, 0.015) if not quick else (0.0,))]
    latency, cpu, r_bb, r_strike, r_servo, r_drake = [], [], [], [], [], []
    per = {t: dict(n=0, ok=0, ratios=[], ms=[], servo=[]) for t in TECHNIQUES}
    delay_s = max(servo_cfg.servo_delay_s)
    geometries, timings = {}, set()
    # The waypoint set is loaded once and each technique's last strike posture kept, as
    # the StrikePlanner does: a robot's next strike starts its IK from its last one, here
    # the neighbouring placement's (the grid is walked in order).
    waypoints = load_waypoints(robot=robot)
    previous = {}
    # Warm up (loads the kernels and fills the caches once, as the StrikePlanner and the
    # demo do before the match).
    warm_up(PlanningModel(robot), waypoints)
    models = [PlanningModel(robot, opponent=placement) for placement in grid]
    pass_medians, reference = [], []
    reference_workload()
    for _ in range(1 if quick else PASSES):
        pass_latency = []
        for model in models:
            reference.append(reference_workload())
            for tech in TECHNIQUES:
                C = model.target_centre_O_to_A(TECHNIQUE_TARGET[tech])
                t0, c0 = time.perf_counter(), time.process_time()
                out = try_plan_strike(StrikeRequest(tech, list(C), "", 1), model=model,
                                      waypoints=waypoints, previous=previous)
                dt = (time.perf_counter() - t0) * 1e3
                dc = (time.process_time() - c0) * 1e3
                if isinstance(out, Plan):
                    previous[(tech, out.side)] = out.postures_servo[2]
                    pass_latency.append(dt)
                    cpu.append(dc)
                    per[tech]["ms"].append(dt)
        pass_medians.append(statistics.median(pass_latency))
        latency += pass_latency
    # The figures of the plans (deterministic), once more over the grid.
    for placement, model in zip(grid, models):
        drake = DrakeToppraParametrizer(model.plant)
        for tech in TECHNIQUES:
            C = model.target_centre_O_to_A(TECHNIQUE_TARGET[tech])
            per[tech]["n"] += 1
            t0 = time.perf_counter()
            out = try_plan_strike(StrikeRequest(tech, list(C), "", 1), model=model,
                                  waypoints=waypoints, previous=previous)
            dt = (time.perf_counter() - t0) * 1e3
            if isinstance(out, Unreachable):
                print(f"{tech} at {placement}: unreachable: {out.message}", file=sys.stderr)
                continue
            previous[(tech, out.side)] = out.postures_servo[2]
            per[tech]["ok"] += 1
            per[tech]["ratios"].append(out.figures["contact_vs_bangbang"])
            geometries[out.figures["geometry"]] = geometries.get(out.figures["geometry"], 0) + 1
            timings.add(out.figures["timing"])
            P = out.postures_servo
            r_bb.append(out.figures["contact_vs_bangbang"])
            r_strike.append(out.figures["strike_vs_bangbang"])
            steps = servo_steps_time(P, robot.velocity_limit, servo_cfg.servo_acceleration_rad_s2,
                                     servo_cfg.time_step_s, delay_s)
            r_servo.append((out.contact_time_s + delay_s) / steps)
            per[tech]["servo"].append(r_servo[-1])
            path = make_path(P, robot.velocity_limit, robot.acceleration_limit)
            a = ToppraParametrizer().parametrize(path, robot.velocity_limit,
                                                 robot.acceleration_limit)
            b = drake.parametrize(path, robot.velocity_limit, robot.acceleration_limit)
            r_drake.append(b.end_time() / a.end_time())
            print(f"{tech:5s} d={placement.distance_m:.2f} y={placement.lateral_m:+.2f} "
                  f"h={placement.height_m:+.3f} plan {dt:6.1f} ms (ik {out.figures['ik_ms']:.1f}"
                  f", {out.figures['ik_attempts']} starts) via {out.figures['windup']:14s} "
                  f"contact {out.contact_time_s:.3f} s strike {out.strike_time_s:.3f} s "
                  f"bb x{r_strike[-1]:.3f} servo-steps {steps:.3f} s x{r_servo[-1]:.3f}",
                  file=sys.stderr)
    # The strikes in simulation: tip speed at the first contact, peak contact force.
    speeds, forces, verdicts = {t: [] for t in TECHNIQUES}, [], []
    planned = {t: [] for t in TECHNIQUES}
    for d in sorted({p.distance_m for p in grid}):
        for tech in TECHNIQUES:
            outcome, contacts, plan = simulate_strike(tech, scene.OpponentPlacement(distance_m=d))
            verdicts.append(outcome.result)
            planned[tech].append(plan.figures["contact_speed_m_s"])
            on = [c for c in contacts if c.on_target]
            if on:
                speeds[tech].append(on[0].tip_speed_m_s)
            forces += [c.peak_force_n for c in contacts]
            print(f"{tech:5s} d={d:.2f} simulated: {outcome.result} tip "
                  f"{on[0].tip_speed_m_s if on else float('nan'):.2f} m/s, peak "
                  f"{max((c.peak_force_n for c in contacts), default=0.0):.1f} N",
                  file=sys.stderr)
    n = sum(p["n"] for p in per.values())
    ok = sum(p["ok"] for p in per.values())
    result = dict(
        plan_median_ms=statistics.median(latency),
        plan_median_ms_per_pass=pass_medians,
        plan_p90_ms=float(np.percentile(latency, 90)),
        plan_max_ms=max(latency),
        plan_cpu_median_ms=statistics.median(cpu),
        plan_cpu_p90_ms=float(np.percentile(cpu, 90)),
        reference_workload_ms=statistics.median(reference),
        plan_vs_reference_ratio=statistics.median(cpu) / statistics.median(reference),
        ik_success_rate=ok / n,
        contact_vs_bangbang_ratio=statistics.median(r_bb),
        contact_vs_bangbang_ratio_max=max(r_bb),
        strike_vs_bangbang_ratio=statistics.median(r_strike),
        strike_vs_bangbang_ratio_max=max(r_strike),
        contact_vs_servo_steps_ratio=statistics.median(r_servo),
        contact_vs_servo_steps_ratio_max=max(r_servo),
        contact_vs_servo_steps_ratio_per_technique={
            t: statistics.median(p["servo"]) if p["servo"] else None for t, p in per.items()},
        servo_delay_s=delay_s,
        drake_toppra_duration_ratio=statistics.median(r_drake),
        contact_speed_setting_m_s=PlannerOptions().contact_speed_m_s,
        contact_tip_speed_m_s=statistics.median([v for vs in speeds.values() for v in vs]),
        contact_tip_speed_m_s_per_technique={t: statistics.median(v) if v else None
                                             for t, v in speeds.items()},
        # What each technique's plans asked of the tip at the first touch: the setting,
        # or less where the joints' limits allow no more (a thrust along the shinai).
        contact_tip_speed_planned_m_s_per_technique={
            t: statistics.median(v) if v else None for t, v in planned.items()},
        peak_contact_force_n=max(forces, default=0.0),
        contact_force_limit_n=MAX_CONTACT_FORCE_N,
        simulated_valid_hits=f"{verdicts.count('valid_hit')}/{len(verdicts)}",
        cases=n, timing=sorted(timings), geometries=geometries)
    for tech, p in per.items():
        result[f"{tech}_success"] = p["ok"] / p["n"]
        result[f"{tech}_max_contact_ratio"] = max(p["ratios"]) if p["ratios"] else None
        result[f"{tech}_median_ms"] = statistics.median(p["ms"]) if p["ms"] else None
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
