"""The ``gaitcast`` command as a user runs it: a real subprocess."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gaitcast.models.imu_io import load_imu


def gaitcast(*args: str, check: bool = False) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "gaitcast", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert result.returncode == 0, result.stderr
    return result


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "gaitcast"
    assert script.exists(), f"no gaitcast script beside {sys.executable}"
    result = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stdout.strip()


def test_usage_lists_only_real_commands():
    result = gaitcast("--help", check=True)
    assert "synth-imu" in result.stdout
    assert gaitcast("no-such-command").returncode == 2


def test_synth_imu_prints_30hz_features_of_the_bundled_walk():
    result = gaitcast("synth-imu", "--bvh", "sample:walk", check=True)
    lines = result.stdout.splitlines()
    assert "273 frames at 30 Hz" in lines[0]
    assert "1814 samples at 200 Hz -> 273 frames at 30 Hz" in lines[1]
    header = lines[2].split()
    assert header == ["t_s", "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"]
    rows = np.array([[float(v) for v in ln.split()] for ln in lines[3:]])
    assert rows.shape == (273, 7)
    # Walking: the shin's mean specific force is about 1 g and its y (along the shin) dominates.
    assert 8.0 < rows[:, 2].mean() < 11.0


def test_synth_imu_writes_streams_and_json(tmp_path):
    npz, csv = tmp_path / "walk.npz", tmp_path / "walk.csv"
    result = gaitcast("synth-imu", "--bvh", "sample:walk", "--rate", "117", "-o", str(npz), "--json", check=True)
    summary = json.loads(result.stdout)
    assert summary["samples"] == len(load_imu(npz)) and summary["native_rate_hz"] == 117.0
    assert len(summary["features"]) == summary["frames"] == 273
    gaitcast("synth-imu", "--bvh", "sample:walk", "--noise", "high", "--misalign", "10", "-o", str(csv), check=True)
    s = load_imu(csv)
    assert s.meta["noise"]["misalign_deg"] == 10.0 and s.rate == 200.0


def test_synth_imu_frame_time_override(fixtures):
    result = gaitcast("synth-imu", "--bvh", str(fixtures / "cmu_daz_walk.bvh"), "--frame-time", str(1 / 60), "--json", check=True)
    summary = json.loads(result.stdout)
    assert summary["mocap_rate_hz"] == pytest.approx(60.0)
    assert summary["frames"] == 30  # 60 frames at 60 Hz: 0.983 s -> frames 0..29 at 30 Hz


def test_synth_imu_plot_is_a_png(tmp_path):
    out = tmp_path / "walk.png"
    gaitcast("synth-imu", "--bvh", "sample:walk", "--plot", str(out), check=True)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_errors_are_one_line_with_exit_codes(tmp_path):
    missing = gaitcast("synth-imu", "--bvh", str(tmp_path / "nope.bvh"))
    assert missing.returncode == 65
    assert "nope.bvh: No such file or directory" in missing.stderr and "Traceback" not in missing.stderr
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n}\n")
    bad = gaitcast("synth-imu", "--bvh", str(broken))
    assert bad.returncode == 65 and "broken.bvh:4: OFFSET needs 3 numbers, found 2" in bad.stderr
    ext = gaitcast("synth-imu", "--bvh", "sample:walk", "-o", str(tmp_path / "x.txt"))
    assert ext.returncode == 78 and "must end in .npz or .csv" in ext.stderr
    sample = gaitcast("synth-imu", "--bvh", "sample:moonwalk")
    assert sample.returncode == 78 and "no bundled sample 'moonwalk'" in sample.stderr
    rate = gaitcast("synth-imu", "--bvh", "sample:walk", "--rate", "-5")
    assert rate.returncode == 2 and "must be positive" in rate.stderr


def test_every_listed_command_has_a_main():
    import importlib

    from gaitcast.cli import COMMANDS

    for name, (module, _) in COMMANDS.items():
        assert callable(getattr(importlib.import_module(module), "main", None)), name


def test_info_names_the_body_licence_and_credits_of_a_bundled_model(capsys):
    from gaitcast.cli import main

    assert main(["info", "--model", "default"]) == 0
    out = capsys.readouterr().out
    assert "body: canonical (VRM 1.0 humanoid bones), 21 joints" in out
    assert "commercial use allowed" in out and "credit: The data used in this project was obtained from mocap.cs.cmu.edu." in out
    assert main(["info", "--model", "bandai-nc", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["commercial_use"] is False and set(info["corpora"]) == {"cmu", "bandai-namco-2"} and isinstance(info["files"], int)
