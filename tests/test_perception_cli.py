"""`shunjun perceive`: snapshot PNG (+ Meshcat page), record, and replay through the same path."""

import json

import numpy as np

from shunjun_drake.cli import main


def test_snapshot_record_and_replay(tmp_path, capsys):
    png = tmp_path / "snap.png"
    assert main(["perceive", "snapshot", "--scenario", "diagrams/sim.yaml", "-o", str(png),
                 "--json"]) == 0
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"
    found = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["targets"]
    assert {t["kind"] for t in found} == {"men", "kote", "do"}

    rec = tmp_path / "rec"
    assert main(["perceive", "record", "--scenario", "diagrams/sim.yaml", "-o", str(rec),
                 "-n", "2"]) == 0
    assert sorted(p.name for p in rec.iterdir()) == ["frame_000000.npz", "frame_000001.npz",
                                                     "meta.json"]
    capsys.readouterr()
    replay_png = tmp_path / "replay.png"
    assert main(["perceive", "snapshot", "--scenario", "diagrams/replay.yaml", "--folder",
                 str(rec), "-o", str(replay_png), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["targets"]
    # The replayed frame 0 is the rendered frame 0: the same detections, to the bit.
    np.testing.assert_allclose(sorted(t["position_C"] for t in replayed),
                               sorted(t["position_C"] for t in found), atol=1e-9)


def test_snapshot_html(tmp_path):
    html = tmp_path / "cloud.html"
    assert main(["perceive", "snapshot", "-o", str(tmp_path / "s.png"), "--html",
                 str(html)]) == 0
    text = html.read_text()
    assert len(text) > 100_000 and "<html" in text.lower()


def test_missing_replay_folder_is_a_clear_error(tmp_path, capsys):
    # argparse refuses it (exit 2), before any work
    assert main(["perceive", "snapshot", "--scenario", "diagrams/replay.yaml", "--folder",
                 str(tmp_path / "nope"), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--folder" in err and "replay folder" in err and "does not exist" in err
    assert "perceive record" in err
    assert list(tmp_path.iterdir()) == []
