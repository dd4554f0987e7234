"""ServoStatus: the value on every ServoInterface's `status` port.

The simulated and the ICS ServoInterface publish the same type, so anything
downstream (the strategy, the CLI, logs) reads one contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shunjun_drake.robot import NUM_JOINTS


@dataclass
class ServoHealth:
    """Counters for one servo (one joint).

    ``transactions`` counts commands, ``retries`` the extra attempts, and
    ``failures`` the commands that failed after every attempt. Each failed
    attempt is counted once by its cause (``timeouts``, ``bad_replies``: a
    wrong echo or reply, ``port_errors``: the port itself failed), so
    ``timeouts + bad_replies + port_errors == retries + failures``.
    """
    transactions: int = 0
    retries: int = 0
    failures: int = 0
    consecutive_failures: int = 0
    timeouts: int = 0
    bad_replies: int = 0
    port_errors: int = 0
    last_latency_s: float = math.nan
    # time.perf_counter() at the last good reply [s] (nan: none yet).
    last_good_s: float = math.nan
    # Fraction of the fault policy's recent updates in which this servo failed.
    recent_miss_fraction: float = 0.0


@dataclass
class ServoStatus:
    """What a ServoInterface reports about itself."""
    # "sim" or "ics".
    backend: str = "sim"
    # "starting", "running", "holding" (last good command held after a fault),
    # "free" (limp on request: the ICS interface's `free` input), "safe_stop_hold",
    # "safe_stop_free".
    mode: str = "running"
    # Commands refused because they were NaN or outside the joint limits.
    rejected_commands: int = 0
    # The newest problem, in words ("" when none).
    last_error: str = ""
    # Per joint, in joint order.
    health: list[ServoHealth] = field(
        default_factory=lambda: [ServoHealth() for _ in range(NUM_JOINTS)])
    # Per joint, the (simulation) time of the update whose reply `position_measured`
    # holds [s] (-inf: no reply yet); None when every reading is fresh (the simulation).
    measured_time_s: list[float] | None = None
    # The (simulation) time of the update this status comes from [s].
    time_s: float = math.nan
    # Periodic updates done so far.
    updates: int = 0
    # Mean wall-clock time of the recent updates [s] (nan: none yet); the loop
    # cannot run faster than 1 / update_duration_s.
    update_duration_s: float = math.nan
    # The (simulation) time the safe stop latched [s] (nan: none).
    safe_stop_time_s: float = math.nan
    # Wall-clock time from the newest good reply of any servo to the latched stop [s].
    safe_stop_latency_s: float = math.nan

    @property
    def ok(self) -> bool:
        return self.mode in ("starting", "running")

    @property
    def safe_stop(self) -> bool:
        return self.mode.startswith("safe_stop")
