"""Scenario configuration of the ICS servo backend."""


import math
from dataclasses import dataclass, field

from shunjun_drake.config import check, spec
from shunjun_drake.ics.protocol import BAUDRATES, POSITION_MAX_ICS, POSITION_MIN_ICS, JointMap
from shunjun_drake.robot import JOINT_NAMES, NUM_JOINTS, PER_JOINT

_DEG = math.pi / 180.0


_COUNTS = dict(lo=POSITION_MIN_ICS, hi=POSITION_MAX_ICS, unit="counts")


@dataclass
class IcsServos:
    """Drive the real KONDO servos over the ICS serial bus.

    All lists are per joint, in joint order (robot.JOINT_NAMES). The ranges
    are the protocol's (IDs 0..31, positions 3500..11500 counts, stretch and
    speed 1..127) and, for times, what a 100 Hz loop on a USB adapter can use.
    """
    # A device path or any pyserial URL (e.g. the pty printed by `shunjun servo emulate`).
    port: str = field(default="/dev/ttyUSB0", metadata=spec(
        nonempty=True, note="a device path or pyserial URL"))
    # 115200, 625000 or 1250000 (set per servo in its EEPROM).
    baudrate: int = field(default=1250000, metadata=spec(
        choices=BAUDRATES, note="run `shunjun servo probe --port PORT` to find it"))
    # Servo IDs of joints 0..4 (all different, a cross check).
    ids: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4],
                           metadata=spec(0, 31, **PER_JOINT))
    # Per-transaction reply margin beyond the wire time [s] (servo turnaround + USB latency).
    timeout_s: float = field(default=0.02, metadata=spec(0, 10, "s", lo_open=True))
    # Command period [s] (100 Hz).
    period_s: float = field(default=0.01, metadata=spec(0, 10, "s", lo_open=True))
    # Extra attempts per transaction after a timeout or a bad reply.
    retries: int = field(default=1, metadata=spec(0, 10))
    # Reply margin for EEPROM and ID commands [s] (an EEPROM write takes ~0.5 s).
    eeprom_timeout_s: float = field(default=1.0, metadata=spec(0, 10, "s", lo_open=True))
    # Set the FTDI latency timer to 1 ms where the port supports it.
    low_latency: bool = True
    # Servo counts at each joint's neutral_angle_rad (within that joint's limits, a cross check).
    neutral_ics: list[int] = field(default_factory=lambda: [7500] * 5,
                                   metadata=spec(**_COUNTS, **PER_JOINT))
    # +1 or -1 per joint: the direction counts grow as the joint angle grows.
    sign: list[int] = field(default_factory=lambda: [1] * 5,
                            metadata=spec(choices=(1, -1), **PER_JOINT))
    # Joint servo angle at neutral_ics [rad]. The defaults centre the servos' 270 deg of
    # travel on RobotParams' default joint ranges (shoulder [-90, 180] deg, elbow [-112, 158]).
    neutral_angle_rad: list[float] = field(
        default_factory=lambda: [45 * _DEG, 0.0, 23 * _DEG, 0.0, 0.0],
        metadata=spec(-math.pi, math.pi, "rad", **PER_JOINT))
    # The servos' EEPROM pulse limits [counts]; commands are clamped into them.
    lower_limit_ics: list[int] = field(default_factory=lambda: [3500] * 5,
                                       metadata=spec(**_COUNTS, **PER_JOINT))
    upper_limit_ics: list[int] = field(default_factory=lambda: [11500] * 5,
                                       metadata=spec(**_COUNTS, **PER_JOINT))
    # Stretch (1..127) and speed (1..127) written to RAM at start; empty = leave as is.
    stretch: list[int] = field(default_factory=list, metadata=spec(
        1, 127, n=(0, NUM_JOINTS), labels=JOINT_NAMES, note="[] leaves the servos' own"))
    speed: list[int] = field(default_factory=list, metadata=spec(
        1, 127, n=(0, NUM_JOINTS), labels=JOINT_NAMES, note="[] leaves the servos' own"))
    # Fault policy. A failed update of a servo holds every joint at its last good command;
    # a safe stop latches after this many consecutive failed updates of any one servo,
    max_consecutive_failures: int = field(default=10, metadata=spec(1, 100000))
    # or when more than max_miss_fraction (0..1] of the last miss_window_updates updates
    # [count] of any one servo failed (a sustained miss rate, e.g. a noisy bus),
    miss_window_updates: int = field(default=50, metadata=spec(1, 100000))
    max_miss_fraction: float = field(default=0.2, metadata=spec(0, 1, lo_open=True))
    # or at once when the port itself fails (adapter unplugged, emulator gone).
    # What a safe stop does: "hold" (keep commanding the last good positions) or "free".
    safe_stop: str = field(default="hold", metadata=spec(choices=("hold", "free")))
    # Warn when the loop's achievable rate (1 / its mean update time over the window) falls
    # below this fraction of 1 / period_s (0 = never warn).
    min_rate_fraction: float = field(default=0.8, metadata=spec(0, 1))
    # Soft start: after capturing the servos' positions, ramp to the input over this time [s].
    soft_start_ramp_s: float = field(default=1.0, metadata=spec(0, 60, "s"))
    # Time constant of the velocity estimate's low-pass filter [s] (0 = raw difference).
    velocity_filter_s: float = field(default=0.02, metadata=spec(0, 10, "s"))

    def cross_checks(self):
        """Rules between fields, as (field, problem) pairs (config.check applies them)."""
        if len(set(self.ids)) != len(self.ids):
            yield "ids", "expected 5 different servo IDs"
        for j in range(NUM_JOINTS):
            lo, hi = self.lower_limit_ics[j], self.upper_limit_ics[j]
            if lo >= hi:
                yield f"lower_limit_ics[{j}]", f"must be below upper_limit_ics[{j}] = {hi}"
            elif not lo <= self.neutral_ics[j] <= hi:
                yield f"neutral_ics[{j}]", f"expected within [{lo}, {hi}] (the EEPROM limits)"

    def validate(self, source: str = "IcsServos") -> "IcsServos":
        """Raise ConfigError naming the first bad field; return self."""
        return check(self, source, fix="Fix it in the scenario's `servos: !IcsServos` block.")

    def joint_maps(self):
        """One protocol.JointMap per joint."""
        return [JointMap(neutral_ics=self.neutral_ics[j], sign=self.sign[j],
                         neutral_angle_rad=self.neutral_angle_rad[j],
                         lower_limit_ics=self.lower_limit_ics[j],
                         upper_limit_ics=self.upper_limit_ics[j]) for j in range(5)]
