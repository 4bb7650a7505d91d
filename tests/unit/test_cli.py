"""The ``gaitcast`` command as a user runs it: a real subprocess."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gaitcast.models.sensor.imu_io import load_imu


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


def test_exit_at_once_flushes_and_keeps_the_code_but_skips_the_teardown():
    """The daemon's exit: what it printed and logged arrives, its exit code is
    kept, a ZeroMQ socket left open with a message no peer takes does not hang it
    (its linger, then closed), and the interpreter's teardown (here an atexit
    hook) does not run."""
    code = (
        "import atexit, logging, sys, zmq\n"
        "from gaitcast.cli import exit_at_once\n"
        "atexit.register(print, 'teardown ran')\n"
        "print('printed', end=''); logging.basicConfig(); logging.getLogger('x').warning('logged')\n"
        "s = zmq.Context.instance().socket(zmq.PUSH); s.connect('tcp://127.0.0.1:9'); s.send(b'for nobody')\n"
        "exit_at_once(3)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert run.returncode == 3, run.stderr
    assert run.stdout == "printed" and "logged" in run.stderr and "teardown ran" not in run.stdout


def test_info_names_the_body_licence_and_credits_of_a_bundled_model(capsys):
    from gaitcast.cli import main

    assert main(["info", "--model", "default"]) == 0
    out = capsys.readouterr().out
    assert "body: canonical (VRM 1.0 humanoid bones), 21 joints" in out
    assert "commercial use allowed" in out and "credit: The data used in this project was obtained from mocap.cs.cmu.edu." in out
    assert main(["info", "--model", "bandai-nc", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["commercial_use"] is False and set(info["corpora"]) == {"cmu", "bandai-namco-2"} and isinstance(info["files"], int)


# --- one exit code per kind of error (README, "Exit codes") ---------------------


def _reads_bvh() -> set[str]:
    """The commands with a --bvh option, from their own parsers."""
    import importlib

    from gaitcast.cli import COMMANDS

    found = set()
    for name, (module, _) in COMMANDS.items():
        build = getattr(importlib.import_module(module), "build_parser", None)
        if build is not None and "--bvh" in build()._option_string_actions:
            found.add(name)
    return found


def test_a_broken_bvh_is_the_same_error_in_every_command_that_reads_bvh(tmp_path, fixtures):
    from gaitcast.errors import BVHError
    from gaitcast.models.motion.bvh import read_bvh

    data = (fixtures / "cmu_daz_walk.bvh").read_bytes()
    broken = tmp_path / "truncated.bvh"
    broken.write_bytes(data[: len(data) // 2])  # a copy cut off in the middle of the motion
    with pytest.raises(BVHError) as reading:
        read_bvh(broken)
    problem = str(reading.value)
    assert problem.startswith(f"{broken}:")
    runs = {
        "synth-imu": ["--bvh", str(broken)],
        "train": ["--bvh", str(broken), "-o", str(tmp_path / "model.gcm")],
        "segment": ["--bvh", str(broken)],
        "evaluate": ["--model", "default", "--bvh", str(broken), "--no-baselines"],
        "emulate": ["--bvh", str(broken), "--duration", "5"],
        "demo": ["--bvh", str(broken), "--headless", "--duration", "5"],
    }
    assert set(runs) == _reads_bvh(), "a command reads BVH and is not checked here (or no longer does)"
    for name, args in runs.items():
        result = gaitcast(name, *args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 65, (name, result.returncode, result.stderr)
        # demo passes on its emulator's error, saying whose it is.
        expected = f"gaitcast demo: error: gaitcast emulate: {problem}" if name == "demo" else f"gaitcast {name}: error: {problem}"
        assert lines == [expected], (name, result.stderr)
    assert not (tmp_path / "model.gcm").exists()


def test_a_broken_model_file_is_78_in_every_command_that_loads_one(tmp_path):
    broken = tmp_path / "broken.gcm"
    broken.write_bytes(b"not a model")
    for name, args in {"info": [], "evaluate": ["--bvh", "sample:walk"], "run": ["--check-config"]}.items():
        result = gaitcast(name, "--model", str(broken), *args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 78 and len(lines) == 1 and str(broken) in lines[0], (name, result.returncode, result.stderr)


def _exit_code_table(readme: str) -> dict[int, set[str]]:
    """The README's "Exit codes" table: exit code -> the error classes its row names."""
    section = readme.split("\n## Exit codes\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| exit")]
    table = {}
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        code = int(cells[0].split()[0])
        assert code not in table, f"exit {code} has two rows"
        table[code] = set(re.findall(r"`([A-Z][A-Za-z]+Error)`", cells[2]))
    return table


def _all_errors() -> list[type]:
    import gaitcast.clients.cmd_record  # noqa: F401 - defines NoFramesError
    import gaitcast.daemon.recording  # noqa: F401 - defines RecordingError
    from gaitcast.errors import GaitcastError

    found, todo = [GaitcastError], [GaitcastError]
    while todo:
        for sub in todo.pop().__subclasses__():
            found.append(sub)
            todo.append(sub)
    return found


def test_the_readme_exit_code_table_is_what_the_code_does(project_root):
    table = _exit_code_table((project_root / "README.md").read_text())
    assert sorted(table) == [0, 1, 2, 65, 69, 78, 130]
    row_of = {name: code for code, names in table.items() for name in names}
    errors = _all_errors()
    for cls in errors:
        named = next((c for c in cls.__mro__ if c.__name__ in row_of), None)
        assert named is not None, f"{cls.__name__} is in no row of the table"
        assert cls.exit_code == row_of[named.__name__], f"{cls.__name__} exits {cls.exit_code}, the table says {row_of[named.__name__]}"
    assert set(row_of) <= {cls.__name__ for cls in errors}, "the table names a class that does not exist"
    # The two codes no error class carries, from the command itself.
    assert gaitcast("synth-imu", "--rate", "-5").returncode == 2
    from gaitcast.errors import ChildError

    assert ChildError("x", 65).exit_code == 65 and ChildError("x", -15).exit_code == 1


# --- gaitcast run --check-config ----------------------------------------------------


@pytest.mark.parametrize("endpoint", ["udp://x", "tcp://127.0.0.1", "tcp://127.0.0.1:99999"])
def test_check_config_refuses_an_endpoint_start_up_would_not_bind(tmp_path, endpoint):
    config = tmp_path / "ped07.toml"
    config.write_text(f'subject = "ped07"\n[publish]\nbind = ["tcp://127.0.0.1:*", "{endpoint}"]\n')
    result = gaitcast("run", "--config", str(config), "--check-config")
    assert result.returncode == 78, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gaitcast run: error: {config}: publish.bind[1] {endpoint!r}: "), result.stderr
    assert result.stdout == ""


def test_check_config_passes_a_good_config_without_binding_its_ports(tmp_path):
    import zmq

    held = zmq.Context.instance().socket(zmq.XPUB)
    held.setsockopt(zmq.LINGER, 0)
    port = held.bind_to_random_port("tcp://127.0.0.1")
    try:
        config = tmp_path / "ped07.toml"
        config.write_text(f'subject = "ped07"\n[publish]\nbind = ["tcp://127.0.0.1:{port}"]\n[control]\nbind = "tcp://127.0.0.1:{port}"\n')
        result = gaitcast("run", "--config", str(config), "--check-config")
        assert result.returncode == 0, result.stderr
        assert f'bind = ["tcp://127.0.0.1:{port}"]' in result.stdout
    finally:
        held.close()


def test_a_folder_without_takes_is_a_data_error_like_a_missing_file(tmp_path):
    from gaitcast.errors import ConfigError, DataError
    from gaitcast.models.motion.samples import expand_bvh

    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(DataError, match="empty: a folder with no .bvh file"):
        expand_bvh([str(tmp_path / "empty")])
    with pytest.raises(ConfigError, match="no bundled sample 'moonwalk'"):  # a name that is no sample: an option
        expand_bvh(["sample:moonwalk"])
