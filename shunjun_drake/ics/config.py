"""Scenario configuration of the ICS servo backend."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class IcsServos:
    """Drive the real KONDO servos over the ICS serial bus."""
    # A device path or any pyserial URL (e.g. the pty printed by `shunjun servo emulate`).
    port: str = "/dev/ttyUSB0"
    # 115200, 625000 or 1250000 (set per servo in its EEPROM).
    baudrate: int = 1250000
    # Servo IDs of joints 0..4.
    ids: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    # Per-transaction reply timeout [s].
    timeout_s: float = 0.02
    # Command period [s] (100 Hz).
    period_s: float = 0.01
