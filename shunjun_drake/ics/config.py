"""Scenario configuration of the ICS servo backend."""


import math
from dataclasses import dataclass, field

from shunjun_drake.errors import ConfigError
from shunjun_drake.ics.protocol import BAUDRATES, POSITION_MAX_ICS, POSITION_MIN_ICS, JointMap

_DEG = math.pi / 180.0


@dataclass
class IcsServos:
    """Drive the real KONDO servos over the ICS serial bus.

    All lists are per joint, in joint order (robot.JOINT_NAMES).
    """
    # A device path or any pyserial URL (e.g. the pty printed by `shunjun servo emulate`).
    port: str = "/dev/ttyUSB0"
    # 115200, 625000 or 1250000 (set per servo in its EEPROM).
    baudrate: int = 1250000
    # Servo IDs of joints 0..4.
    ids: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    # Per-transaction reply margin beyond the wire time [s] (servo turnaround + USB latency).
    timeout_s: float = 0.02
    # Command period [s] (100 Hz).
    period_s: float = 0.01
    # Extra attempts per transaction after a timeout or a bad reply.
    retries: int = 1
    # Reply margin for EEPROM and ID commands [s] (an EEPROM write takes ~0.5 s).
    eeprom_timeout_s: float = 1.0
    # Set the FTDI latency timer to 1 ms where the port supports it.
    low_latency: bool = True
    # Servo counts at each joint's neutral_angle_rad.
    neutral_ics: list[int] = field(default_factory=lambda: [7500] * 5)
    # +1 or -1 per joint: the direction counts grow as the joint angle grows.
    sign: list[int] = field(default_factory=lambda: [1] * 5)
    # Joint servo angle at neutral_ics [rad]. The defaults centre the servos' 270 deg of
    # travel on RobotParams' default joint ranges (shoulder [-90, 180] deg, elbow [-112, 158]).
    neutral_angle_rad: list[float] = field(
        default_factory=lambda: [45 * _DEG, 0.0, 23 * _DEG, 0.0, 0.0])
    # The servos' EEPROM pulse limits [counts]; commands are clamped into them.
    lower_limit_ics: list[int] = field(default_factory=lambda: [3500] * 5)
    upper_limit_ics: list[int] = field(default_factory=lambda: [11500] * 5)
    # Stretch (1..127) and speed (1..127) written to RAM at start; empty = leave as is.
    stretch: list[int] = field(default_factory=list)
    speed: list[int] = field(default_factory=list)
    # Fault policy. A failed update of a servo holds every joint at its last good command;
    # a safe stop latches after this many consecutive failed updates of any one servo,
    max_consecutive_failures: int = 10
    # or when more than max_miss_fraction (0..1] of the last miss_window_updates updates
    # [count] of any one servo failed (a sustained miss rate, e.g. a noisy bus),
    miss_window_updates: int = 50
    max_miss_fraction: float = 0.2
    # or at once when the port itself fails (adapter unplugged, emulator gone).
    # What a safe stop does: "hold" (keep commanding the last good positions) or "free".
    safe_stop: str = "hold"
    # Warn when the loop's achievable rate (1 / its mean update time over the window) falls
    # below this fraction of 1 / period_s (0 = never warn).
    min_rate_fraction: float = 0.8
    # Soft start: after capturing the servos' positions, ramp to the input over this time [s].
    soft_start_ramp_s: float = 1.0
    # Time constant of the velocity estimate's low-pass filter [s] (0 = raw difference).
    velocity_filter_s: float = 0.02

    def validate(self, source: str = "IcsServos") -> "IcsServos":
        """Raise ConfigError naming the first bad field; return self."""

        def bad(name, value, want):
            raise ConfigError(f"{source}: field `{name}` = {value!r} is invalid: {want}. "
                              f"Fix it in the scenario's `servos: !IcsServos` block.")

        if self.baudrate not in BAUDRATES:
            bad("baudrate", self.baudrate, f"expected one of {list(BAUDRATES)} "
                f"(run `shunjun servo probe --port {self.port}` to find it)")
        if not isinstance(self.port, str) or not self.port:
            bad("port", self.port, "expected a device path or pyserial URL")
        for name in ("ids", "neutral_ics", "sign", "neutral_angle_rad", "lower_limit_ics",
                     "upper_limit_ics"):
            v = getattr(self, name)
            if not isinstance(v, (list, tuple)) or len(v) != 5:
                bad(name, v, "expected a list of 5 values, one per joint")
        if any(not isinstance(i, int) or not 0 <= i <= 31 for i in self.ids):
            bad("ids", self.ids, "expected integers 0..31")
        if len(set(self.ids)) != 5:
            bad("ids", self.ids, "expected 5 different servo IDs")
        if any(s not in (1, -1) for s in self.sign):
            bad("sign", self.sign, "expected +1 or -1 per joint")
        for j in range(5):
            lo, hi = self.lower_limit_ics[j], self.upper_limit_ics[j]
            if not POSITION_MIN_ICS <= lo < hi <= POSITION_MAX_ICS:
                bad(f"lower_limit_ics[{j}]/upper_limit_ics[{j}]", (lo, hi),
                    f"expected {POSITION_MIN_ICS} <= lower < upper <= {POSITION_MAX_ICS}")
            if not lo <= self.neutral_ics[j] <= hi:
                bad(f"neutral_ics[{j}]", self.neutral_ics[j], f"expected within [{lo}, {hi}]")
        for name in ("stretch", "speed"):
            v = getattr(self, name)
            if v and (len(v) != 5 or any(not isinstance(x, int) or not 1 <= x <= 127 for x in v)):
                bad(name, v, "expected [] or 5 integers 1..127")
        for name in ("timeout_s", "period_s", "eeprom_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 10):
                bad(name, v, "expected a time in seconds within (0, 10]")
        if not isinstance(self.retries, int) or not 0 <= self.retries <= 10:
            bad("retries", self.retries, "expected an integer 0..10")
        for name in ("max_consecutive_failures", "miss_window_updates"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100000:
                bad(name, v, "expected an integer count 1..100000")
        for name, lo_open in (("max_miss_fraction", True), ("min_rate_fraction", False)):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                    or not (0 < v if lo_open else 0 <= v) or v > 1):
                bad(name, v, f"expected a fraction in {'(0' if lo_open else '[0'}, 1]")
        if self.safe_stop not in ("hold", "free"):
            bad("safe_stop", self.safe_stop, "expected \"hold\" or \"free\"")
        if not 0 <= self.soft_start_ramp_s <= 60:
            bad("soft_start_ramp_s", self.soft_start_ramp_s, "expected seconds within [0, 60]")
        if not 0 <= self.velocity_filter_s <= 10:
            bad("velocity_filter_s", self.velocity_filter_s, "expected seconds within [0, 10]")
        return self

    def joint_maps(self):
        """One protocol.JointMap per joint."""
        return [JointMap(neutral_ics=self.neutral_ics[j], sign=self.sign[j],
                         neutral_angle_rad=self.neutral_angle_rad[j],
                         lower_limit_ics=self.lower_limit_ics[j],
                         upper_limit_ics=self.upper_limit_ics[j]) for j in range(5)]
