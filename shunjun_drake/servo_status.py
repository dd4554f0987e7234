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
    """Counters for one servo (one joint)."""
    transactions: int = 0
    retries: int = 0
    failures: int = 0
    consecutive_failures: int = 0
    last_latency_s: float = math.nan


@dataclass
class ServoStatus:
    """What a ServoInterface reports about itself."""
    # "sim" or "ics".
    backend: str = "sim"
    # "starting", "running", "holding" (last good command held after a fault),
    # "safe_stop_hold", "safe_stop_free".
    mode: str = "running"
    # Commands refused because they were NaN or outside the joint limits.
    rejected_commands: int = 0
    # The newest problem, in words ("" when none).
    last_error: str = ""
    # Per joint, in joint order.
    health: list[ServoHealth] = field(
        default_factory=lambda: [ServoHealth() for _ in range(NUM_JOINTS)])

    @property
    def ok(self) -> bool:
        return self.mode in ("starting", "running")
