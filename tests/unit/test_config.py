"""The daemon's TOML configuration: strict keys and types with the key path in
every error, every mistake of a file at once, endpoints checked by transport and
address, what ``--check-config`` checks beyond the file (check_resources),
overrides, and a round trip through to_toml."""

import pytest

from gaitcast.daemon.config import check_resources, load_config, to_toml
from gaitcast.errors import ConfigError


def write(tmp_path, text):
    path = tmp_path / "gaitcast.toml"
    path.write_text(text)
    return path


def test_defaults_without_a_file():
    c = load_config()
    assert c.subject == "ped01" and c.sensor.rate_hz == 200.0 and c.model.path == "default"
    assert c.publish.bind == ["tcp://127.0.0.1:5555"] and c.runtime.variant == "online"


def test_file_and_overrides(tmp_path):
    path = write(tmp_path, 'subject = "ped07"\n[sensor]\nurl = "/dev/ttyACM3"\nrate_hz = 400\nfirmware = "3"\n[runtime]\nwindow = 20\nvariant = "window"\n')
    c = load_config(path, {"sensor.url": "socket://127.0.0.1:7000", "publish.bind": ["tcp://0.0.0.0:6000"]})
    assert c.subject == "ped07" and c.sensor.url == "socket://127.0.0.1:7000" and c.sensor.rate_hz == 400.0 and c.sensor.firmware == "3"
    assert c.runtime.window == 20 and c.runtime.variant == "window" and c.publish.bind == ["tcp://0.0.0.0:6000"]


@pytest.mark.parametrize(
    "text, message",
    [
        ('subjekt = "x"\n', "subjekt: unknown key"),
        ('[sensor]\nrate = 200\n', "sensor.rate: unknown key"),
        ('[sensor]\nrate_hz = "fast"\n', "sensor.rate_hz: expected a number"),
        ('[sensor]\nrate_hz = 5000\n', "a 3-Space streams at 1 to 1000 Hz"),
        ('[sensor]\nfirmware = 3\n', "sensor.firmware: expected a string"),
        ('[sensor]\nfirmware = "4"\n', "sensor.firmware '4': one of auto, 2, 3"),
        ('[publish]\nbind = ["tcp://127.0.0.1:1", 5]\n', r"publish.bind\[1\]: expected a string"),
        ('[publish]\nbind = ["localhost:5555"]\n', "expected a ZeroMQ endpoint"),
        ('[publish]\nimu = 1\n', "publish.imu: expected true or false"),
        ('[runtime]\nvariant = "offline"\n', "variant 'offline'"),
        ('[runtime]\nk = 2.5\n', "runtime.k: expected an integer"),
        ('subject = "ped 07"\n', "subject"),
        ('sensor = 3\n', "sensor: expected a table"),
        ('[sensor\n', "not valid TOML"),
    ],
)
def test_errors_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as e:
        load_config(write(tmp_path, text))
    assert str(tmp_path) in str(e.value) and e.value.exit_code == 78


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "absent.toml")


def test_to_toml_round_trip(tmp_path):
    c = load_config(write(tmp_path, 'subject = "ped07"\n[runtime]\nk = 8\nfoot_cleanup = true\n'))
    again = load_config(write(tmp_path, to_toml(c)))
    assert again == c


def test_the_example_config_is_valid_and_shows_the_defaults(project_root):
    assert load_config(project_root / "deploy" / "gaitcast.example.toml") == load_config()


def test_an_override_into_a_value_that_is_not_a_table(tmp_path):
    with pytest.raises(ConfigError, match="sensor: expected a table"):
        load_config(write(tmp_path, 'sensor = "x"\n'), {"sensor.url": "/dev/ttyACM0"})


def test_half_configured_curve_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="curve: set both"):
        load_config(write(tmp_path, '[curve]\nauthorized_clients = "/etc/gaitcast/clients"\n'))


def test_every_mistake_of_a_file_is_reported_at_once(tmp_path):
    path = write(tmp_path, 'subjekt = "x"\n[sensor]\nrate_hz = "fast"\n[publish]\nbind = ["tcp://127.0.0.1"]\n[runtime]\nvariant = "offline"\nk = -1\n')
    with pytest.raises(ConfigError) as e:
        load_config(path)
    lines = str(e.value).splitlines()
    assert [line.split(": ", 2)[1] for line in lines] == ["subjekt", "sensor.rate_hz", "runtime.variant", "runtime.k", "publish.bind[0] 'tcp://127.0.0.1'"], lines
    assert all(line.startswith(f"{path}: ") for line in lines)
    assert "unknown key" in lines[0] and "expected a number" in lines[1] and "variant 'offline'" in lines[2] and "k must be >= 0" in lines[3]


def test_one_mistake_is_one_line():
    with pytest.raises(ConfigError) as e:
        load_config(None, {"sensor.rate_hz": 5000})
    assert str(e.value) == "config: sensor.rate_hz 5000.0: a 3-Space streams at 1 to 1000 Hz"


@pytest.mark.parametrize(
    "endpoint, message",
    [
        ("udp://x", "transport 'udp' cannot be bound by the daemon: one of tcp, ipc, inproc"),
        ("tcp://127.0.0.1", "expected tcp://HOST:PORT"),
        ("tcp://127.0.0.1:99999", "port '99999': 0 to 65535"),
        ("tcp://127.0.0.1:-1", "port '-1'"),
        ("tcp://:5555", "expected tcp://HOST:PORT"),
        ("tcp://[::1]:5555", "IPv6 is not enabled"),
        ("tcp://300.1.2.3:5555", "not an IPv4 address"),
        ("tcp://a host:5555", "host 'a host'"),
        ("inproc://", "expected inproc://NAME"),
        ("ipc://", "expected ipc://PATH"),
    ],
)
def test_endpoints_are_checked_by_transport_and_address(endpoint, message):
    with pytest.raises(ConfigError) as e:
        load_config(None, {"publish.bind": ["tcp://127.0.0.1:*", endpoint]})
    assert str(e.value).startswith(f"config: publish.bind[1] {endpoint!r}: ") and message in str(e.value)
    with pytest.raises(ConfigError, match=r"^config: control\.bind "):
        load_config(None, {"control.bind": endpoint})


@pytest.mark.parametrize("endpoint", ["tcp://127.0.0.1:5555", "tcp://*:*", "tcp://0.0.0.0:0", "tcp://localhost:5555", "tcp://eth0:5555", "ipc://*", "ipc:///run/gaitcast/ped07", "inproc://poses"])
def test_endpoints_libzmq_binds_are_accepted(endpoint):
    assert load_config(None, {"publish.bind": [endpoint], "control.bind": ""}).publish.bind == [endpoint]


@pytest.mark.parametrize("receiver, message", [(":39539", "expected HOST:PORT"), ("unity-pc:0", "port '0': 1 to 65535"), ("unity-pc:70000", "port '70000'"), ("unity-pc:vmc", "port 'vmc'")])
def test_vmc_receivers_are_checked(tmp_path, receiver, message):
    path = write(tmp_path, f'[vmc]\nto = ["127.0.0.1:39539", "{receiver}"]\n')
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value).startswith(f"{path}: vmc.to[1] {receiver!r}: ") and message in str(e.value) and "\n" not in str(e.value)
    assert load_config(write(tmp_path, '[vmc]\nto = ["127.0.0.1:39539", "[::1]:39540", "unity-pc"]\n')).vmc.to[2] == "unity-pc"


def test_check_resources_passes_the_defaults():
    check_resources(load_config())


def test_check_resources_reports_what_start_up_would_refuse(tmp_path):
    broken = tmp_path / "broken.gcm"
    broken.write_bytes(b"not a model")
    in_the_way = tmp_path / "file"
    in_the_way.write_text("")
    config = load_config(None, {
        "model.path": str(broken),
        "curve.server_secret_key": str(tmp_path / "absent.key_secret"), "curve.authorized_clients": str(tmp_path / "no-such-folder"),
        "publish.bind": ["tcp://127.0.0.1:*", f"ipc://{tmp_path}/absent/socket"],
        "record.enabled": True, "record.directory": str(in_the_way / "recordings"),
    })
    with pytest.raises(ConfigError) as e:
        check_resources(config, "ped07.toml")
    lines = str(e.value).splitlines()
    assert [line.split(": ", 2)[1].split(" ")[0] for line in lines] == [
        "model.path", "curve.server_secret_key", "curve.authorized_clients", "publish.bind[1]", "record.directory",
    ], lines
    assert all(line.startswith("ped07.toml: ") for line in lines)
    assert str(broken) in lines[0] and "not a readable CURVE key file" in lines[1] and "does not exist" in lines[3] and "is not a folder" in lines[4]


def test_check_resources_refuses_the_learned_estimator_of_a_model_without_one():
    check_resources(load_config(None, {"runtime.estimator": "learned"}))  # the default model has one
    with pytest.raises(ConfigError, match=r"^config: runtime\.estimator: 'learned' with the model bandai-nc: .*no learned estimator"):
        check_resources(load_config(None, {"runtime.estimator": "learned", "model.path": "bandai-nc"}))


def test_check_resources_refuses_more_ensemble_members_than_the_model_holds():
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.motion.samples import resolve_model
    from gaitcast.models.runtime.network import members_of

    held = members_of(HierarchicalModel.load(resolve_model("default")).arrays)
    check_resources(load_config(None, {"runtime.members": held}))
    with pytest.raises(ConfigError, match=rf"^config: runtime\.members: {held + 1} with the model default, whose learned estimator has {held}$"):
        check_resources(load_config(None, {"runtime.members": held + 1}))
    check_resources(load_config(None, {"runtime.members": held + 1, "runtime.estimator": "hmm"}))  # the HMM runs no network
    with pytest.raises(ConfigError, match="members must be >= 0"):
        load_config(None, {"runtime.members": -1})


def test_check_resources_refuses_a_sensor_rate_the_models_anti_alias_filter_cannot_run_at():
    check_resources(load_config(None, {"sensor.rate_hz": 17.0}))  # the default's 8 Hz low-pass needs more than 16 Hz
    with pytest.raises(ConfigError, match=r"^config: sensor\.rate_hz 10: the model default's anti-alias filter: an anti-alias cutoff of 8 Hz needs a sample rate above 16 Hz, got 10$"):
        check_resources(load_config(None, {"sensor.rate_hz": 10.0}))
    check_resources(load_config(None, {"sensor.rate_hz": 10.0, "model.path": "bandai-nc"}))  # made before the filter: none


def test_check_resources_checks_the_recording_folder_only_when_recording_from_start(tmp_path):
    in_the_way = tmp_path / "file"
    in_the_way.write_text("")
    directory = str(in_the_way / "recordings")
    check_resources(load_config(None, {"record.directory": directory}))
    with pytest.raises(ConfigError, match=r"^config: record\.directory .*: .*file is not a folder$"):
        check_resources(load_config(None, {"record.enabled": True, "record.directory": directory}))
    check_resources(load_config(None, {"record.enabled": True, "record.directory": str(tmp_path / "new" / "recordings")}))
    assert not (tmp_path / "new").exists(), "the check created the folder"
