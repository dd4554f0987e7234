"""The operator's keyboard: a terminal in raw mode (termios, no root, no global hooks).

:class:`KeyboardOperator` puts the terminal it is given (stdin by default) in
raw mode, shows the keys (:data:`KEYS`) on screen, and turns each key press
into a command pushed to a :class:`~.commands.QueueSource` that the
RefereeSystem polls; each key is echoed with what it did, an unknown key is
shown and ignored. Ctrl-C (byte 3 in raw mode) is a safe stop: 待て at once,
then every servo free after ``free_after_s``. :func:`status_line` formats the
line the operator watches (mode, clock, score, last detection, bus health).
The terminal's settings are restored on :meth:`KeyboardOperator.close`.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import threading
import tty

from shunjun_drake.match.commands import COMMANDS, QueueSource

#: Key -> command. Letters for the referee and the operator, digits for decisions.
KEYS = {
    "h": "hajime", " ": "mate", "f": "mate_free", "y": "yame",
    "r": "relax", "e": "estop", "c": "clear",
    "m": "debug_men", "k": "debug_kote", "d": "debug_do", "t": "debug_tsuki",
    "C": "recalibrate",
    "1": "point_us", "2": "point_them", "3": "foul_us", "4": "foul_them", "T": "timeout_us",
    "q": "quit",
}
CTRL_C = "\x03"


def key_name(key: str) -> str:
    return {" ": "space", CTRL_C: "Ctrl-C"}.get(key, key if key.isprintable() else repr(key))


def key_table() -> str:
    """The keys and what each does, one per line."""
    lines = [f"  {key_name(k):>6}  {c:<12} {COMMANDS[c]}" for k, c in KEYS.items()]
    lines.append(f"  {'Ctrl-C':>6}  {'safe stop':<12} 待て now, then free all, then quit")
    return "keys:\r\n" + "\r\n".join(lines) + "\r\n"


def bus_health(servo) -> str:
    """A ServoStatus in a few words: its mode, failed and retried transactions."""
    if servo is None:
        return "-"
    failures = sum(h.failures for h in servo.health)
    retries = sum(h.retries for h in servo.health)
    return f"{servo.mode} {failures} failed {retries} retried"


def status_line(status, now_s: float, *, detection: str = "", bus: str = "") -> str:
    """mode | clock and score | last detection | bus health (a RefereeStatus; `bus` from
    :func:`bus_health`)."""
    parts = [f"mode {status.mode}{' (free)' if status.free else ''}",
             status.clock.status(now_s)]
    if status.fault:
        parts.append(f"FAULT {status.fault[:40]}")
    parts.append(f"seen {detection or '-'}")
    parts.append(f"bus {bus or '-'}")
    return " | ".join(parts)


class KeyboardOperator:
    """Reads keys from a terminal in raw mode on a thread and pushes their commands.

    Args:
        queue: where the commands go (the RefereeSystem's source).
        fd: the terminal's file descriptor (stdin's by default); not a terminal:
            keys are read as they come, without raw mode.
        out: where the screen text goes (the same terminal by default).
        free_after_s: Ctrl-C's wait between 待て and free [s].
    """

    def __init__(self, queue: QueueSource, *, fd: int | None = None, out=None,
                 free_after_s: float = 1.0):
        self.queue = queue
        self._fd = sys.stdin.fileno() if fd is None else fd
        self._out = out if out is not None or os.isatty(self._fd) else sys.stdout
        self._free_after_s = float(free_after_s)
        self._saved = None
        if os.isatty(self._fd):
            self._saved = termios.tcgetattr(self._fd)
            tty.setraw(self._fd)
        self._wake_r, self._wake_w = os.pipe()
        self._running = True
        self.log: list[tuple[str, str]] = []       # (key, what it did)
        self.write(key_table())
        self._thread = threading.Thread(target=self._loop, name="operator-keys", daemon=True)
        self._thread.start()

    def write(self, text: str) -> None:
        if self._out is not None:
            self._out.write(text)
            self._out.flush()
        else:
            os.write(self._fd, text.encode())

    def show_status(self, line: str) -> None:
        """Rewrite the status line in place."""
        self.write("\r\x1b[K" + line)

    def _loop(self) -> None:
        while self._running:
            r, _, _ = select.select((self._fd, self._wake_r), (), (), 0.5)
            if self._wake_r in r or not self._running:
                return
            try:
                data = os.read(self._fd, 64)
            except OSError:
                return
            if not data:
                return
            for key in data.decode(errors="replace"):
                self._press(key)

    def _press(self, key: str) -> None:
        if key == CTRL_C:
            self.queue.push("mate")
            self._say(key, "safe stop: 待て now, free all in "
                           f"{self._free_after_s:g} s, then quit")
            timer = threading.Timer(self._free_after_s, self._free_and_quit)
            timer.daemon = True
            timer.start()
            return
        command = KEYS.get(key)
        if command is None:
            self._say(key, "unknown key: ignored (the keys are listed above)")
            return
        self.queue.push(command)
        self._say(key, f"{command}: {COMMANDS[command]}")

    def _free_and_quit(self) -> None:
        self.queue.push("estop")
        self.queue.push("quit")

    def _say(self, key: str, what: str) -> None:
        self.log.append((key, what))
        self.write(f"\r\x1b[Kkey {key_name(key)}: {what}\r\n")

    def close(self) -> None:
        """Stop reading and restore the terminal."""
        if not self._running:
            return
        self._running = False
        os.write(self._wake_w, b"x")
        self._thread.join(2.0)
        os.close(self._wake_r)
        os.close(self._wake_w)
        if self._saved is not None:
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)

    def __enter__(self) -> "KeyboardOperator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
