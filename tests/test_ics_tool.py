"""`shunjun servo ...` against the pty emulator.

Replies get a margin a busy machine meets: ANSWER for commands to servos that answer
(waited out only if something fails), SCAN where absent IDs are tried (each waits it out).
"""

import json
import subprocess
import sys

import pytest

from shunjun_drake.cli import main
from shunjun_drake.cli.servo import load_eeprom
from shunjun_drake.ics import protocol as P
from shunjun_drake.ics.emulator import EmulatedServo, IcsEmulator

ANSWER = ["--timeout", "0.5"]
SCAN = ["--timeout", "0.05"]


@pytest.fixture
def emu():
    with IcsEmulator(eeprom_write_s=0.01) as e:
        yield e


def run(capsys, *argv):
    rc = main(["servo", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_scan_get_set_move_free(emu, capsys):
    assert run(capsys, "scan", "--port", emu.port, *SCAN) == (0, "0 1 2 3 4\n", "")
    p = ["--port", emu.port, *ANSWER]
    rc, out, _ = run(capsys, "get", *p, "4", "stretch")
    assert rc == 0 and out == "servo 4: stretch 60\n"
    rc, out, _ = run(capsys, "set", *p, "4", "speed", "100")
    assert rc == 0 and emu.servos[4].speed == 100
    rc, out, _ = run(capsys, "get", *p, "4", "temperature")
    assert "degC" in out
    rc, out, _ = run(capsys, "move", *p, "1", "8000")
    assert rc == 0 and emu.servos[1].target_ics == 8000 and not emu.servos[1].free
    rc, out, _ = run(capsys, "free", *p, "1")
    assert rc == 0 and emu.servos[1].free
    commands = emu.commands
    rc, out, err = run(capsys, "move", *p, "1", "12000")
    assert rc == 2 and "argument position: 12000 is outside" in err and "11500" in err
    assert emu.commands == commands  # refused before a byte was sent


def test_limits_need_the_eeprom_flag_and_back_up(emu, capsys, tmp_path):
    p = ["--port", emu.port, *ANSWER]
    rc, _, err = run(capsys, "set", *p, "2", "limits", "4000", "11000")
    assert rc == 1 and "--write-eeprom" in err and emu.servos[2].lower_ics == 3500
    backup = tmp_path / "b.json"
    rc, out, err = run(capsys, "set", *p, "2", "limits", "4000", "11000", "--write-eeprom",
                       "--backup", str(backup))
    assert rc == 0, err
    assert (emu.servos[2].lower_ics, emu.servos[2].upper_ics) == (4000, 11000)
    assert load_eeprom(backup).lower_limit_ics == 3500  # the backup is the old image
    assert "verified" in out
    rc, out, _ = run(capsys, "get", *p, "2", "limits")
    assert out == "servo 2: limits 4000 11000 counts\n"


def test_eeprom_save_edit_write(emu, capsys, tmp_path):
    p = ["--port", emu.port, *ANSWER]
    f = tmp_path / "e.json"
    rc, out, _ = run(capsys, "eeprom", *p, "3", "--save", str(f))
    assert rc == 0 and "upper_limit_ics" in out
    d = json.loads(f.read_text())
    assert d["format"] == "shunjun-ics-eeprom/1" and d["servo_id"] == 3
    assert d["nibbles"] == emu.servos[3].eeprom and d["fields"]["id"] == 3
    assert d["nibbles_hex"].startswith("050a") and d["nibbles"][:2] == [5, 10]
    d["fields"]["stretch"] = 90
    f.write_text(json.dumps(d))
    rc, _, err = run(capsys, "eeprom", *p, "3", "--load", str(f))
    assert rc == 1 and "--write-eeprom" in err
    rc, out, err = run(capsys, "eeprom", *p, "3", "--load", str(f), "--write-eeprom",
                       "--backup", str(tmp_path / "bk.json"))
    assert rc == 0, err
    assert P.EepromImage.from_nibbles(emu.servos[3].eeprom).stretch == 90
    assert load_eeprom(tmp_path / "bk.json").stretch == 60
    # a file for another servo is refused
    rc, _, err = run(capsys, "eeprom", *p, "4", "--load", str(f), "--write-eeprom")
    assert rc == 1 and "ID 3" in err


def test_set_id_refuses_several_servos(emu, capsys):
    rc, _, err = run(capsys, "set-id", "--port", emu.port, *SCAN, "9")
    assert rc == 1 and "servos [0, 1, 2, 3, 4] answer" in err
    assert sorted(emu.servos) == [0, 1, 2, 3, 4]


def test_set_id_single_servo(capsys):
    with IcsEmulator([EmulatedServo(id=4)]) as e:
        rc, out, err = run(capsys, "set-id", "--port", e.port, *SCAN, "9")
        assert rc == 0, err
        assert out == "servo 4 is now servo 9\n" and list(e.servos) == [9]


def test_bad_input_messages(emu, capsys, tmp_path):
    rc, _, err = run(capsys, "scan", "--port", str(tmp_path / "ttyUSB7"))
    assert rc == 1 and "--port" in err
    rc, _, err = run(capsys, "get", "--port", emu.port, *SCAN, "12", "speed")
    assert rc == 1 and "servo 12" in err and "probe" in err
    # garbage on the line: every reply has a wrong ID
    emu.inject("wrong_id", count=10, servo_id=1)
    rc, _, err = run(capsys, "get", "--port", emu.port, *ANSWER, "1", "speed")
    assert rc == 1 and "servo 1: bad reply" in err and "another talker" in err
    rc, _, err = run(capsys, "get", "--port", emu.port, *SCAN, "1", "position")
    assert rc == 1 and "ICS 3.5" in err


def test_emulate_subcommand_prints_the_pty():
    proc = subprocess.Popen([sys.executable, "-m", "shunjun_drake.cli", "servo", "emulate",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/")
        from shunjun_drake.ics.bus import IcsBus
        with IcsBus(port, 1250000, timeout_s=0.1) as bus:
            assert bus.scan(range(6)) == [0, 1, 2, 3, 4]
    finally:
        proc.terminate()
        proc.wait(5)
