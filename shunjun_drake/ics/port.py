"""The serial port of an ICS bus: finding the adapter, opening it, explaining its errors.

:func:`open_port` opens any pyserial URL at 8E1 in raw mode (c_iflag = 0, so
0x0D arrives as 0x0D; the kondo-ics ICRNL mistake is not repeated here) and
*exclusively* (pyserial's flock on POSIX), so a second host on the same bus
is refused; :func:`port_error` turns what pyserial raised into a
ServoPortError that says what to do, naming the program that holds the port
(:func:`lock_holder`).

A Linux pty drops PARENB, and glibc's ``tcsetattr`` then reports EINVAL
when nothing else it asked for changed (ics-protocol.md section 12); the
opening and the baud-rate change step through another rate when that
happens, so a pty that nobody parks (see the emulator) opens too.
"""

from __future__ import annotations

import errno
import os
import select
import termios

import serial
import serial.tools.list_ports

from shunjun_drake.errors import ServoPortError

#: KONDO Dual USB Adapter (HS), USB VID:PID.
ADAPTER_VID = 0x165C
ADAPTER_PID = 0x0008

_SERIAL_ERRORS = (serial.SerialException, termios.error, OSError, ValueError)


def find_adapter_ports() -> list[str]:
    """Device paths of the attached KONDO Dual USB adapters (USB id 165C:0008)."""
    return [p.device for p in serial.tools.list_ports.comports()
            if p.vid == ADAPTER_VID and p.pid == ADAPTER_PID]


def lock_holder(path: str) -> str:
    """'pid N (its command line)' of the process holding an flock on path; '' if unknown.

    Best effort from /proc/locks (Linux); nothing is opened but that file.
    """
    try:
        st = os.stat(path)
        with open("/proc/locks") as f:
            lines = f.read().splitlines()
    except OSError:
        return ""
    for line in lines:
        parts = line.split()  # 1: FLOCK  ADVISORY  WRITE 4242 00:18:3 0 EOF
        if len(parts) < 6 or parts[1] != "FLOCK":
            continue
        try:
            major, minor, ino = parts[5].split(":")
            pid = int(parts[4])
            if int(ino) != st.st_ino or os.makedev(int(major, 16), int(minor, 16)) != st.st_dev:
                continue
        except ValueError:
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            cmd = ""
        return f"pid {pid}" + (f" ({cmd[:160]})" if cmd else "")
    return ""


def hung_up(fd: int) -> bool:
    """Does the descriptor report a hang-up or an error (POLLHUP, POLLERR, POLLNVAL)?"""
    p = select.poll()
    p.register(fd, select.POLLIN)
    return any(ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL) for _, ev in p.poll(0))


def port_error(url: str, e: Exception) -> ServoPortError:
    """The ServoPortError for what opening url raised: the cause and what to do."""
    err = getattr(e, "errno", None)
    text = str(e)
    if err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY) or "exclusively lock" in text:
        holder = lock_holder(url)
        return ServoPortError(
            f"another program holds {url}: {holder + ' has it locked' if holder else text}; "
            f"stop it or pass another --port (two hosts on one bus garble each other's "
            f"replies)")
    if err == errno.EACCES or "Permission denied" in text:
        return ServoPortError(
            f"permission denied opening servo port {url}: add your user to the `dialout` group "
            f"(sudo usermod -aG dialout $USER, then log in again) or pass another --port")
    if err in (errno.ENOENT, errno.ENODEV, errno.ENXIO) or "No such file" in text \
            or "could not open port" in text:
        found = find_adapter_ports()
        hint = (f"KONDO adapters found: {found}" if found else
                "no KONDO Dual USB adapter (165C:0008) is attached; plug it in, bind ftdi_sio "
                "(see docs), or start `shunjun servo emulate`")
        return ServoPortError(f"cannot open servo port {url}: {text}. {hint}; pass it with --port")
    return ServoPortError(f"servo port {url}: {text}")


def _einval(e: Exception) -> bool:
    return ("Invalid argument" in str(e) or getattr(e, "errno", None) == errno.EINVAL
            or (isinstance(e, termios.error) and bool(e.args) and e.args[0] == errno.EINVAL))


def open_port(url: str, baudrate: int) -> serial.SerialBase:
    """Open url (a device or any pyserial URL) for ICS: 8E1, raw, non-blocking, exclusive."""
    try:
        ser = serial.serial_for_url(url, baudrate=baudrate, bytesize=serial.EIGHTBITS,
                                    parity=serial.PARITY_EVEN, stopbits=serial.STOPBITS_ONE,
                                    timeout=0, write_timeout=1.0, exclusive=True,
                                    do_not_open=True)
    except (ValueError, serial.SerialException) as e:
        raise port_error(url, e) from e
    try:
        ser.open()
        return ser
    except (serial.SerialException, termios.error, OSError) as e:
        if not _einval(e):
            raise port_error(url, e) from e
    # The pty quirk: open at another rate, then step to the wanted one.
    last = None
    for alt in (38400, 57600):
        try:
            ser.baudrate = alt
            ser.open()
            ser.baudrate = baudrate
            return ser
        except _SERIAL_ERRORS as e:
            last = e
            try:
                ser.close()
            except (OSError, serial.SerialException):
                pass
    raise port_error(url, last) from last


def set_baudrate(ser: serial.SerialBase, baudrate: int, url: str) -> None:
    """Switch an open port to baudrate (through another rate if a pty refuses)."""
    if ser.baudrate == baudrate:
        return  # re-applying the same settings is refused by a pty
    try:
        ser.baudrate = baudrate
    except _SERIAL_ERRORS:
        try:  # the pty quirk again: change the speed in two steps
            ser.baudrate = 38400
            ser.baudrate = baudrate
        except _SERIAL_ERRORS as e:
            raise ServoPortError(f"{url}: cannot set {baudrate} baud: {e}") from e
