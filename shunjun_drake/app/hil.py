"""Hardware in the loop: the ICS emulator in its own process, its pty for the real station.

`diagrams/hil.yaml` is the real station (``!IcsServos``, every byte through
pyserial and the IcsServoInterface) with ``port: emulator``: whoever runs it
starts `shunjun servo emulate` in another process (:class:`EmulatorProcess`)
and puts the pty it prints in the scenario (:func:`with_port`), as
``shunjun run --scenario hil`` and the tests do (:func:`emulated` does both
for any command that drives the servos: ``shunjun calibrate collect``). The emulated servos move at
their own rated speeds by the wall clock, as real ones do, and the camera
(``!MirrorCamera``) renders the mirror plant they move.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import signal
import subprocess
import sys

from shunjun_drake.errors import ConfigError, ServoPortError
from shunjun_drake.ics.config import IcsServos
from shunjun_drake.station.scenario import Scenario, validate_scenario

log = logging.getLogger(__name__)

#: The port of a scenario that runs on the emulator started for it.
EMULATOR_PORT = "emulator"


def needs_emulator(scenario: Scenario) -> bool:
    """True when the scenario's servos are the emulator to be started (``port: emulator``)."""
    return isinstance(scenario.servos, IcsServos) and scenario.servos.port == EMULATOR_PORT


@contextlib.contextmanager
def emulated(scenario: Scenario, source: str = "scenario", **emulator):
    """`scenario` as it is, or, when its servos are on ``port: emulator``, on the pty of
    an EmulatorProcess(**emulator) started for it and stopped at the end."""
    if not needs_emulator(scenario):
        yield scenario
        return
    with EmulatorProcess(**emulator) as process:
        yield with_port(scenario, process.port, source)


def with_port(scenario: Scenario, port: str | None, source: str = "scenario", *,
              baudrate: int | None = None) -> Scenario:
    """A copy of `scenario` with its IcsServos on `port` (None: its own) at `baudrate`
    (None: its own).

    Raises:
        ConfigError: the scenario's servos are not IcsServos.
    """
    if not isinstance(scenario.servos, IcsServos):
        raise ConfigError(f"{source} uses `servos: !{type(scenario.servos).__name__}`; a serial "
                          f"port, a baud rate or the emulator need `servos: !IcsServos`")
    changes = {k: v for k, v in (("port", port), ("baudrate", baudrate)) if v}
    return validate_scenario(dataclasses.replace(
        scenario, servos=dataclasses.replace(scenario.servos, **changes)), source)


class EmulatorProcess:
    """`shunjun servo emulate` in a child process; a context manager.

    Args:
        fault_rate: the emulator's random fault probability per answered command.
        seed: seed of its fault draws.
        ids: the servo IDs on its bus.
        byte_log: where it writes every command it receives (``--byte-log``;
            ics.emulator.read_byte_log reads it), or None. Replaced if present.

    The port is :attr:`port` once started; :meth:`kill` ends the emulator at
    once (the port dies under the station, as an unplugged adapter's), and
    :attr:`summary` holds what it printed at its end (commands, faults).
    """

    def __init__(self, *, fault_rate: float = 0.0, seed: int = 0, ids=(0, 1, 2, 3, 4),
                 byte_log=None):
        self.fault_rate, self.seed, self.ids = float(fault_rate), int(seed), list(ids)
        self.byte_log = byte_log
        self.port: str | None = None
        self.summary = ""
        self._proc: subprocess.Popen | None = None

    def start(self) -> "EmulatorProcess":
        cmd = [sys.executable, "-m", "shunjun_drake.cli", "servo", "emulate",
               "--ids", ",".join(map(str, self.ids)), "--fault-rate", repr(self.fault_rate),
               "--seed", str(self.seed)]
        if self.byte_log is not None:
            cmd += ["--byte-log", str(self.byte_log), "--force"]
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True)
        port = self._proc.stdout.readline().strip()
        if not port:
            err = self._proc.communicate(timeout=10)[1].strip()
            raise ServoPortError(f"the ICS emulator did not start ({' '.join(cmd)}): "
                                 f"{err.splitlines()[-1] if err else 'no output'}")
        self.port = port
        log.info("ICS emulator (pid %d) on %s, fault rate %g", self._proc.pid, port,
                 self.fault_rate)
        return self

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send `sig` to the emulator (default SIGKILL: it dies without a word)."""
        if self.running:
            log.warning("killing the ICS emulator (pid %d, signal %d)", self._proc.pid, sig)
            self._proc.send_signal(sig)

    def stop(self) -> None:
        """End the emulator (SIGINT: it prints its counts) and collect its summary."""
        if self._proc is None:
            return
        if self.running:
            self._proc.send_signal(signal.SIGINT)
        try:
            _, err = self._proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            _, err = self._proc.communicate()
        lines = [x for x in (err or "").splitlines() if "commands" in x]
        self.summary = lines[-1].strip() if lines else ""
        if not self.summary:      # it ended without its counts: say how, for the log
            tail = " | ".join((err or "").strip().splitlines()[-3:])
            log.warning("the ICS emulator (exit code %s) printed no counts; its last words: %s",
                        self._proc.returncode, tail or "none")
        self._proc = None

    def __enter__(self) -> "EmulatorProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
