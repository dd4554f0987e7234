"""`shunjun servo ...`: a KONDO ICS servo tool (like the seed author's kondo-ics tools).

Subcommands: ports, probe, scan, set-id, get, set, move, free, eeprom, emulate,
identify (cli/identify.py).
Every one that talks to servos takes ``--port`` (a device or pyserial URL;
default: the one attached KONDO Dual USB adapter, USB id 165C:0008) and
``--baud``.

EEPROM files are JSON (format ``shunjun-ics-eeprom/1``)::

    {"format": "shunjun-ics-eeprom/1", "servo_id": 2, "baudrate": 1250000,
     "fields": {"stretch": 60, "speed": 127, ..., "id": 2},
     "nibbles": [5, 10, ...64 values 0..15...], "nibbles_hex": "5a78..."}

``nibbles`` is the raw image (the truth, reserved areas included);
``fields`` are the named values decoded from it (reference section 9). When
a file is written back, a field that differs from the nibbles wins. EEPROM
writes need ``--write-eeprom``; the tool first saves a backup of the current
image, then writes and verifies by reading back.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

from shunjun_drake.atomic import write_text
from shunjun_drake.cli.identify import add_subparser_identify
from shunjun_drake.cli.options import (
    BAUD,
    PORT,
    PROBABILITY,
    SEED,
    SERVO_ID,
    SERVO_IDS,
    InputFile,
    Number,
    OutputFile,
    add_force,
)
from shunjun_drake.config import load_yaml, yaml_file
from shunjun_drake.errors import (
    ConfigError,
    ServoPortError,
    ServoProtocolError,
    ServoTimeoutError,
    ServoValueError,
)
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.bus import IcsBus, probe_baudrate
from shunjun_drake.ics.emulator import IcsEmulator, default_servos
from shunjun_drake.ics.port import find_adapter_ports
from shunjun_drake.servo_model import ServoDynamics

logger = logging.getLogger(__name__)

EEPROM_FORMAT = "shunjun-ics-eeprom/1"
#: The longest reply margin [s]: a servo answers within a few ms; longer is a typo.
MAX_TIMEOUT_S = 1.0


# --------------------------------------------------------------------------- files

def eeprom_to_json(image: P.EepromImage, servo_id: int, baudrate: int | None = None) -> dict:
    d = image.as_dict()
    nib = d.pop("nibbles")
    d.pop("header")
    return {"format": EEPROM_FORMAT, "servo_id": servo_id, "baudrate": baudrate,
            "header_ok": image.header_ok, "fields": d, "nibbles": nib,
            "nibbles_hex": bytes(nib).hex()}


def save_eeprom(path, image: P.EepromImage, servo_id: int, baudrate: int | None = None) -> Path:
    """Write the image as JSON atomically."""
    path = Path(path)
    text = json.dumps(eeprom_to_json(image, servo_id, baudrate), indent=1)
    write_text(path, text + "\n")
    return path


def load_eeprom(path) -> P.EepromImage:
    """Read a file written by save_eeprom; fields override the raw nibbles."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"EEPROM file {path}: cannot read it as JSON: {e}") from e
    if not isinstance(d, dict) or d.get("format") != EEPROM_FORMAT or "nibbles" not in d:
        raise ConfigError(f"EEPROM file {path}: not a {EEPROM_FORMAT} file (save one with "
                          f"`shunjun servo eeprom ID --save FILE`)")
    try:
        return P.EepromImage.from_dict({**d.get("fields", {}), "nibbles": d["nibbles"]})
    except (ServoValueError, ServoProtocolError) as e:
        raise ConfigError(f"EEPROM file {path}: {e}") from e


# --------------------------------------------------------------------------- helpers

def _port(args) -> str:
    if args.port:
        return args.port
    found = find_adapter_ports()
    if len(found) == 1:
        return found[0]
    if not found:
        raise ServoPortError("no KONDO Dual USB adapter (USB id 165C:0008) found; pass --port "
                             "(e.g. /dev/ttyUSB0, or the pty printed by `shunjun servo emulate`)")
    raise ServoPortError(f"several KONDO adapters found {found}; choose one with --port")


def _bus(args) -> IcsBus:
    return IcsBus(_port(args), args.baud, timeout_s=args.timeout, retries=1)


def _backup_path(args, sid: int) -> Path:
    if getattr(args, "backup", None):
        return Path(args.backup)
    return Path(f"eeprom-servo{sid}-{time.strftime('%Y%m%d-%H%M%S')}.json")


def _write_eeprom(bus: IcsBus, sid: int, image: P.EepromImage, args) -> P.EepromImage:
    current = bus.read_eeprom(sid)
    backup = save_eeprom(_backup_path(args, sid), current, sid, bus.baudrate)
    print(f"servo {sid}: backup of the current EEPROM saved to {backup}")
    back = bus.write_eeprom(sid, image, verify=True)
    print(f"servo {sid}: EEPROM written and verified by reading back")
    return back


# --------------------------------------------------------------------------- commands

def _cmd_ports(args) -> int:
    import serial.tools.list_ports
    ports = serial.tools.list_ports.comports()
    if not ports:
        print("no serial ports found")
    for p in ports:
        mark = "  <- KONDO Dual USB adapter" if (p.vid, p.pid) == (0x165C, 0x0008) else ""
        vidpid = f"{p.vid:04X}:{p.pid:04X}" if p.vid is not None else "-"
        print(f"{p.device}\t{vidpid}\t{p.description}{mark}")
    return 0


def _cmd_probe(args) -> int:
    baud, ids = probe_baudrate(_port(args), args.ids, timeout_s=args.timeout)
    print(f"servos {ids} answer at {baud} baud")
    return 0


def _cmd_scan(args) -> int:
    with _bus(args) as bus:
        found = bus.scan(args.ids, args.timeout)
    if not found:
        raise ServoTimeoutError(f"no servo answered at {args.baud} baud on {bus.url}; check "
                                f"power and the adapter's ICS mode, or find the rate with "
                                f"`shunjun servo probe`")
    print(" ".join(str(i) for i in found))
    return 0


def _cmd_set_id(args) -> int:
    P.check_id(args.new_id)
    with _bus(args) as bus:
        found = bus.scan(range(32), args.timeout)
        if len(found) > 1:
            raise ServoValueError(f"servos {found} answer on the bus; an ID write renumbers every "
                                  f"servo. Connect only the one servo to renumber")
        if not found:
            raise ServoTimeoutError(f"no servo answers at {args.baud} baud; connect one servo, "
                                    f"check its power, or find its rate with `shunjun servo probe`")
        old = bus.read_id()
        got = bus.write_id(args.new_id)
        if not bus.ping(args.new_id):
            raise ServoTimeoutError(f"servo renumbered {old} -> {got} but does not answer as "
                                    f"{args.new_id}; power-cycle it and scan again")
    print(f"servo {old} is now servo {args.new_id}")
    return 0


def _cmd_get(args) -> int:
    sid = P.check_id(args.id)
    with _bus(args) as bus:
        if args.param == "limits":
            img = bus.read_eeprom(sid)
            print(f"servo {sid}: limits {img.lower_limit_ics} {img.upper_limit_ics} counts")
        elif args.param == "position":
            try:
                print(f"servo {sid}: position {bus.read_position(sid)} counts")
            except ServoTimeoutError:
                raise ServoTimeoutError(
                    f"servo {sid} does not answer the ICS 3.6 position read (an ICS 3.5 servo "
                    f"never does); `shunjun servo free {sid}` reports the position but turns the "
                    f"torque off") from None
        else:
            raw = bus.read_parameter(sid, args.param)
            extra = ""
            if args.param == "current":
                a, rev = P.current_a(raw)
                extra = f" (~{a:.1f} A{' reverse' if rev else ''})"
            elif args.param == "temperature":
                extra = f" (~{P.temperature_c(raw):.0f} degC, +-3)"
            print(f"servo {sid}: {args.param} {raw}{extra}")
    return 0


def _cmd_set(args) -> int:
    sid = P.check_id(args.id)
    vals = args.values
    with _bus(args) as bus:
        if args.param == "limits":
            if len(vals) != 2:
                raise ConfigError("`set ID limits LOWER UPPER` takes two counts")
            lo, hi = vals
            if not (3500 <= lo <= 7000 and 8000 <= hi <= 11500):
                raise ServoValueError(f"servo {sid}: limits {lo} {hi} outside lower 3500..7000, "
                                      f"upper 8000..11500 (reference section 9)")
            if not args.write_eeprom:
                raise ConfigError(f"servo {sid}: the limits live in the EEPROM; add "
                                  f"--write-eeprom to write it (a backup is saved first)")
            img = bus.read_eeprom(sid)
            img.lower_limit_ics, img.upper_limit_ics = lo, hi
            _write_eeprom(bus, sid, img, args)
            print(f"servo {sid}: limits {lo} {hi}")
        else:
            if len(vals) != 1:
                raise ConfigError(f"`set ID {args.param} VALUE` takes one value")
            name = {"current-limit": "current", "temperature-limit": "temperature"}.get(
                args.param, args.param)
            bus.write_parameter(sid, name, vals[0])
            print(f"servo {sid}: {args.param} {vals[0]} (RAM; lost at power-off)")
    return 0


def _cmd_move(args) -> int:
    """Move to a position; the servo clamps it to its EEPROM limits, so say what it took."""
    sid, want = P.check_id(args.id), P.check_position(args.position, args.id)
    with _bus(args) as bus:
        img = bus.read_eeprom(sid)
        lo, hi = img.lower_limit_ics, img.upper_limit_ics
        took = min(max(want, lo), hi)
        m = bus.set_position(sid, took)
    if took != want:
        print(f"servo {sid}: target {took} (asked {want}, clamped to its EEPROM limits "
              f"{lo}..{hi}), was at {m} counts")
    else:
        print(f"servo {sid}: target {took}, was at {m} counts")
    return 0


def _cmd_free(args) -> int:
    P.check_id(args.id)
    with _bus(args) as bus:
        m = bus.free(args.id)
    print(f"servo {args.id}: free at {m} counts")
    return 0


def _cmd_eeprom(args) -> int:
    sid = P.check_id(args.id)
    with _bus(args) as bus:
        if args.load:
            image = load_eeprom(args.load)
            if not args.write_eeprom:
                raise ConfigError(f"servo {sid}: writing {args.load} to the EEPROM needs "
                                  f"--write-eeprom (a backup is saved first)")
            if image.id != sid:
                raise ServoValueError(f"servo {sid}: {args.load} carries ID {image.id}; writing it "
                                      f"would renumber the servo. Edit `fields.id` or use set-id")
            image = _write_eeprom(bus, sid, image, args)
        else:
            image = bus.read_eeprom(sid)
        if args.save:
            print(f"servo {sid}: EEPROM saved to {save_eeprom(args.save, image, sid, bus.baudrate)}")
    d = eeprom_to_json(image, sid, args.baud)
    for k, v in d["fields"].items():
        print(f"  {k:18s} {v}")
    print(f"  {'nibbles':18s} {d['nibbles_hex']}")
    return 0


# --------------------------------------------------------------------------- parser

def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=PORT, default=None,
                   help="device or pyserial URL (default: the attached KONDO adapter)")
    p.add_argument("--baud", type=BAUD, default=1250000,
                   help=", ".join(map(str, P.BAUDRATES)) + " (default 1250000)")
    p.add_argument("--timeout", type=Number(float, 0.0, MAX_TIMEOUT_S, lo_open=True),
                   default=0.02, help=f"reply margin [s] (at most {MAX_TIMEOUT_S:g})")


def add_subparser(subparsers, name: str = "servo", help: str = "KONDO ICS servo tool") -> None:
    parser = subparsers.add_parser(name, help=help, description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="servo_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda a: (parser.print_help(), 2)[1])

    p = sub.add_parser("ports", help="list serial ports; mark KONDO adapters (165C:0008)")
    p.set_defaults(func=_cmd_ports)

    for cmd, fn, hlp in (("probe", _cmd_probe, "find the baud rate the servos answer at"),
                         ("scan", _cmd_scan, "list the IDs that answer")):
        p = sub.add_parser(cmd, help=hlp)
        _common(p)
        p.add_argument("--ids", type=SERVO_IDS, default="0-31",
                       help="IDs to try, e.g. 0-31 or 0,1,2")
        p.set_defaults(func=fn)
    sub.choices["probe"].set_defaults(timeout=0.01)

    p = sub.add_parser("set-id", help="renumber the single servo on the bus")
    _common(p)
    p.add_argument("new_id", type=SERVO_ID)
    p.set_defaults(func=_cmd_set_id)

    p = sub.add_parser("get", help="read stretch/speed/current/temperature/limits/position")
    _common(p)
    p.add_argument("id", type=SERVO_ID)
    p.add_argument("param", choices=("stretch", "speed", "current", "temperature", "limits",
                                     "position"))
    p.set_defaults(func=_cmd_get)

    p = sub.add_parser("set", help="write stretch/speed/current-limit/temperature-limit (RAM) "
                                   "or limits LOWER UPPER (EEPROM, with --write-eeprom)")
    _common(p)
    p.add_argument("id", type=SERVO_ID)
    p.add_argument("param", choices=("stretch", "speed", "current-limit", "temperature-limit",
                                     "limits"))
    p.add_argument("values", type=Number(int, 1, P.POSITION_MAX_ICS), nargs="+",
                   help="one value (RAM parameters: 1..127, current-limit 1..63) or the "
                        "limits LOWER UPPER in counts")
    p.add_argument("--write-eeprom", action="store_true", help="allow the EEPROM write")
    p.add_argument("--backup", default=None, type=OutputFile(),
                   help="backup file (default eeprom-servoN-TIME.json)")
    add_force(p, "the backup file")
    p.set_defaults(func=_cmd_set)

    p = sub.add_parser("move", help="move one servo to a position (counts 3500..11500)")
    _common(p)
    p.add_argument("id", type=SERVO_ID)
    p.add_argument("position", type=Number(int, P.POSITION_MIN_ICS, P.POSITION_MAX_ICS),
                   help=f"counts {P.POSITION_MIN_ICS}..{P.POSITION_MAX_ICS}")
    p.set_defaults(func=_cmd_move)

    p = sub.add_parser("free", help="turn one servo's torque off; prints its position")
    _common(p)
    p.add_argument("id", type=SERVO_ID)
    p.set_defaults(func=_cmd_free)

    p = sub.add_parser("eeprom", help="read (and --save) or --load --write-eeprom the EEPROM")
    _common(p)
    p.add_argument("id", type=SERVO_ID)
    p.add_argument("--save", default=None, type=OutputFile(),
                   help="save the image to this JSON file (atomic)")
    p.add_argument("--load", default=None, type=InputFile("EEPROM file"),
                   help="an EEPROM JSON file to write")
    p.add_argument("--write-eeprom", action="store_true", help="allow the EEPROM write")
    p.add_argument("--backup", default=None, type=OutputFile(),
                   help="backup file (default eeprom-servoN-TIME.json)")
    add_force(p, "the --save and --backup files")
    p.set_defaults(func=_cmd_eeprom)

    add_subparser_emulate(sub)
    add_subparser_identify(sub)


def add_subparser_emulate(sub, name="emulate"):
    """`shunjun servo emulate` ."""
    p = sub.add_parser(name, help="run the ICS bus emulator on a pty; prints the port path")
    p.add_argument("--ids", type=SERVO_IDS, default="0,1,2,3,4",
                   help="servo IDs, e.g. 0,1,2,3,4 or 0-4")
    p.add_argument("--fault-rate", type=PROBABILITY, default=0.0,
                   help="random fault probability per answered command, 0..1")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--ics", choices=("3.5", "3.6"), default="3.5", help="emulated ICS version")
    p.add_argument("--duration", type=Number(float, 0.0), default=0.0,
                   help="stop after this many s (0: never)")
    p.add_argument("--dynamics", type=InputFile("servo dynamics YAML"), default=None,
                   help="per-joint speed_rad_s, acceleration_rad_s2, delay_s (YAML; default: "
                        "rated speeds, instant acceleration, no delay)")
    p.add_argument("--byte-log", type=OutputFile(), default=None,
                   help="write every command received, one line each: monotonic time [s] "
                        "and its bytes in hex")
    add_force(p, "the --byte-log file")
    p.set_defaults(func=_run_emulate)
    return p


def _run_emulate(args) -> int:
    ids = args.ids
    dynamics = None
    if args.dynamics:
        dynamics = load_yaml(ServoDynamics, yaml_file(args.dynamics, "servo dynamics"),
                             fix="Fix it in the servo dynamics YAML.")
    servos = default_servos(ids, dynamics)
    for s in servos:
        s.ics_version = args.ics
    emu = IcsEmulator(servos, fault_rate=args.fault_rate, seed=args.seed,
                      byte_log=args.byte_log)
    with emu:
        print(emu.port, flush=True)
        sys.stderr.write(f"ICS emulator: servos {ids} on {emu.port}; Ctrl-C to stop\n")
        t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
        try:
            while time.monotonic() < t_end:
                time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
        except KeyboardInterrupt:
            pass
        sys.stderr.write(f"ICS emulator: {emu.commands} commands, faults {dict(emu.faults)}\n")
    return 0
