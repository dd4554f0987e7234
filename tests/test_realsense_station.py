"""The real station with its RealSense camera, without hardware: `!IcsServos` over the ICS
emulator and the device camera playing a RealSense recording of the simulated camera
(`shunjun perceive record-realsense`). Snapshot and calibration collection work on it,
and a calibration made with another camera is refused."""
import dataclasses
import hashlib
import json
import logging

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from shunjun_drake.app.collect import CollectOptions, collect_samples, marker_from_detector
from shunjun_drake.app.fight import FightOptions, fight
from shunjun_drake.calibration import read_samples
from shunjun_drake.calibration.io import (
    CHECKSUM_KEY,
    Calibration,
    load_calibration,
    save_calibration,
)
from shunjun_drake.calibration.model import PARAMETER_NAMES
from shunjun_drake.camera.config import SIM_SERIAL, RealSenseCamera
from shunjun_drake.cli import main
from shunjun_drake.cli.perceive import take_snapshot
from shunjun_drake.errors import CalibrationError
from shunjun_drake.ics.emulator import IcsEmulator
from shunjun_drake.robot import CHUDAN_RAD, nominal
from shunjun_drake.station.builder import make_station
from shunjun_drake.station.camera import make_camera_scene
from shunjun_drake.station.scenario import load_scenario
from tests.test_bout import true_calibration

pytest.importorskip("pyrealsense2", reason="the RealSense tests need the realsense extra")


@pytest.fixture
def emu():
    with IcsEmulator() as e:
        yield e


@pytest.fixture(scope="module")
def marker_db3(tmp_path_factory):
    """Four frames of the simulated camera, the marker on the shinai in view, recorded as a
    RealSense file with `shunjun perceive record-realsense` from a user's scenario."""
    tmp = tmp_path_factory.mktemp("rs_marker")
    scenario = tmp / "marker.yaml"
    scenario.write_text("camera: !SimCamera {}\ncalibration_marker: true\n")
    path = tmp / "marker.db3"
    assert main(["perceive", "record-realsense", "--scenario", str(scenario), str(path),
                 "--frames", "4"]) == 0
    return path, scenario


def _real(port: str, **changes):
    """The shipped `real` scenario (RealSense camera) on `port`, with a short soft start."""
    scenario = load_scenario("real")
    assert isinstance(scenario.camera, RealSenseCamera) and scenario.camera.serial == ""
    scenario.servos = dataclasses.replace(scenario.servos, port=port, soft_start_ramp_s=0.2)
    return dataclasses.replace(scenario, **changes)


def test_snapshot_of_the_real_scenario_playing_a_recording(marker_db3, tmp_path, capsys):
    path, scenario_file = marker_db3
    out = tmp_path / "snap.png"
    assert main(["perceive", "snapshot", "--scenario", "real", "--playback", str(path),
                 "-o", str(out), "--json"]) == 0
    targets = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["targets"]
    assert out.stat().st_size > 10_000
    # The targets the simulated camera's first frame shows, within a few millimetres.
    _, expected, _, _ = take_snapshot(load_scenario(scenario_file))
    assert sorted(t["kind"] for t in targets) == sorted(t.kind for t in expected) == [
        "do", "kote", "men"]
    for t in expected:
        got = next(g for g in targets if g["kind"] == t.kind)
        assert np.linalg.norm(np.asarray(got["position_C"]) - t.position_C) < 0.003, t.kind


def test_collect_on_the_emulated_servos_with_the_realsense_playing(emu, marker_db3, tmp_path):
    path, scenario_file = marker_db3
    scenario = _real(emu.port, camera=dataclasses.replace(load_scenario("real").camera,
                                                          playback=str(path), loop=True))
    # What the detector finds in the simulated frames the recording was made from.
    _, sim_targets, _, _ = take_snapshot(load_scenario(scenario_file))
    sim_marker = marker_from_detector(_first_frame(scenario_file).point_cloud_C)
    assert sim_marker is not None and sim_targets
    out = tmp_path / "real.jsonl"
    # The recorded marker stays where it was recorded while the arm moves, so the gate
    # against the model's prediction is opened wide.
    samples = collect_samples("real", str(out), n=3, scenario=scenario,
                              options=CollectOptions(initial_gate_m=10.0))
    header, written = read_samples(out, robot="nominal")
    assert header.camera == "RealSenseCamera" and header.camera_serial == SIM_SERIAL
    assert len(samples) == len(written) == 3
    for s in written:
        np.testing.assert_allclose(s.q_measured, s.q_commanded, atol=0.02)
        # The marker measured through the device camera is the simulated one (the
        # marker's frames differ by noise only): within a few millimetres.
        assert np.linalg.norm(np.asarray(s.marker_C) - sim_marker) < 0.004
    assert emu.commands > 3 * 5 * 10


def test_the_station_reports_a_lost_camera_on_its_status_port(emu, marker_db3):
    path, _ = marker_db3
    station = make_station(_real(emu.port, camera=RealSenseCamera(playback=str(path))))
    try:
        assert station.camera_serial() == SIM_SERIAL
        sim = Simulator(station)
        context = sim.get_mutable_context()
        station.GetInputPort("position").FixValue(
            context, np.asarray(station.scenario.initial_position_rad))
        sim.Initialize()
        status = station.GetOutputPort("camera_status")
        assert status.Eval(context).ok
        sim.AdvanceTo(5.0 / 30.0)  # four frames, then the recording ends
        lost = status.Eval(context)
        assert lost.state == "lost" and lost.frames == 4 and "ended" in lost.error
        assert "lost" in lost.describe() and "4 frames" in lost.describe()
    finally:
        station.close()


def _first_frame(scenario_file):
    scene, _ = make_camera_scene(load_scenario(scenario_file))
    context = scene.CreateDefaultContext()
    Simulator(scene, context).Initialize()
    return scene.GetOutputPort("camera_frame").Eval(context)


def _calibration(path, serial):
    robot = nominal()
    calib = Calibration(robot_name=robot.name, camera_serial=serial,
                        upper_arm_m=robot.upper_arm_m, lower_arm_m=robot.lower_arm_m,
                        wrist_to_tip_m=robot.wrist_to_tip_m,
                        std={n: 1e-3 for n in PARAMETER_NAMES})
    return save_calibration(calib, path)


def test_a_calibration_for_another_camera_serial_is_refused(marker_db3, tmp_path, caplog):
    path, _ = marker_db3
    ours = _calibration(tmp_path / "sim.yaml", SIM_SERIAL)
    theirs = _calibration(tmp_path / "d435.yaml", "123456789012")
    assert load_calibration(theirs).camera_serial == "123456789012"
    camera = f"camera: !RealSenseCamera {{playback: '{path}'}}\n"
    # The recording's camera is the simulated one: its calibration applies ...
    make_station(load_scenario(data=f"{camera}calibration: {ours}")).close()
    # ... another camera's is refused, naming both, on the device camera and the
    # simulated one alike.
    for scenario in (f"{camera}calibration: {theirs}",
                     f"camera: !SimCamera {{}}\ncalibration: {theirs}"):
        with pytest.raises(CalibrationError, match="'123456789012'.*'sim'"):
            make_station(load_scenario(data=scenario))
    # A calibration written before calibrations named their camera loads (camera
    # unknown) and is accepted with a warning.
    text = ours.read_text()
    body = "".join(line for line in text.splitlines(keepends=True)
                   if not line.startswith(("camera_serial:", CHECKSUM_KEY)))
    old = tmp_path / "old.yaml"
    old.write_text(f"{body}{CHECKSUM_KEY}: {hashlib.sha256(body.encode()).hexdigest()}\n")
    assert load_calibration(old).camera_serial == ""
    with caplog.at_level(logging.WARNING, logger="shunjun_drake"):
        make_station(load_scenario(data=f"{camera}calibration: {old}")).close()
    assert "records no camera" in caplog.text


@pytest.mark.slow
def test_a_recording_that_ends_mid_bout_stops_the_strikes_and_holds(emu, tmp_path):
    """The device camera plays a recording of the simulated camera that ends 1.5 s into a
    bout on the emulated servos: the camera is lost and keeps its last frame, the frame
    gate lets no strike start once that frame is too old, the arm holds in chudan and the
    figures say so; the servos run on (no safe stop)."""
    (tmp_path / "camera.yaml").write_text("camera: !SimCamera {}\n")
    recording = tmp_path / "opponent.db3"
    assert main(["perceive", "record-realsense", "--scenario", str(tmp_path / "camera.yaml"),
                 str(recording), "--frames", "45"]) == 0          # 1.5 s at 30 Hz
    truth = save_calibration(true_calibration(load_scenario("real").robot),
                             tmp_path / "truth.yaml")
    scenario = _real(emu.port, camera=RealSenseCamera(playback=str(recording)),
                     calibration=str(truth))
    figures = fight(scenario, FightOptions(duration_s=5.0, settle_s=0.3))
    assert figures["bout_s"] == 5.0 and not figures["safe_stop"]
    assert figures["servo_mode"] == "running" and figures["out_of_limit_commands"] == 0
    starts = [d["start_s"] for d in figures["strike_details"]]
    assert starts and max(starts) < 1.5 + 0.5          # none after the last frame's max age
    assert figures["camera_stalls"] == 1 and not figures["camera_fresh"]
    assert figures["camera_stale_s"] > 2.5 and "holding in chudan" in figures["camera_status"]
    maps = scenario.servos.joint_maps()
    held = [maps[j].to_rad(emu.servos[i].target_ics) for j, i in enumerate(scenario.servos.ids)]
    np.testing.assert_allclose(held, CHUDAN_RAD, atol=0.01)
