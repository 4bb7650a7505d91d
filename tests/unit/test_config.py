"""The daemon's TOML configuration: strict keys and types with the key path in
every error, overrides, and a round trip through to_toml."""

import pytest

from gaitcast.daemon.config import load_config, to_toml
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
