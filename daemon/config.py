"""The daemon's configuration: one TOML file, validated strictly, plus a few
command-line overrides.

Unknown keys and wrong types are errors that name the key path
(``publish.bind[1]: expected a string``); every error is a :class:`ConfigError`
(exit 78, which the systemd unit does not restart on). An example with every key
and its default: ``deploy/gaitcast.example.toml`` (:func:`example_toml` writes it).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from gaitcast.errors import ConfigError, ProtocolError
from gaitcast.models.runtime import RuntimeConfig
from gaitcast.protocol.tss3 import FIRMWARE_CHOICES
from gaitcast.protocol.wire import check_subject


@dataclass
class SensorConfig:
    """``[sensor]``: where the 3-Space is and how fast it streams."""

    url: str = "/dev/ttyACM0"
    """pyserial URL: ``/dev/ttyACM0``, ``/dev/gaitcast/<serial>``, ``socket://host:port``."""
    rate_hz: float = 200.0
    """Native streaming rate (1 to 1000 Hz)."""
    stall_timeout_s: float = 1.0
    """Seconds without a packet before the driver reconnects."""
    firmware: str = "auto"
    """Protocol generation: ``auto`` (detected on every connect), ``2`` (firmware
    2.x) or ``3`` (TSS firmware 3; needs the ``tss3`` extra)."""


@dataclass
class ModelConfig:
    """``[model]``: which model file (``default``: the bundled one)."""

    path: str = "default"


@dataclass
class PublishConfig:
    """``[publish]``: the ZeroMQ side."""

    bind: list[str] = field(default_factory=lambda: ["tcp://127.0.0.1:5555"])
    """Endpoints the XPUB socket binds (``tcp://0.0.0.0:5555`` for the LAN; port
    ``*`` picks a free one, printed at start)."""
    send_hwm: int = 300
    """Messages queued per subscriber before ZeroMQ drops for that subscriber
    (5 s of poses and imu messages at 30 Hz): bounds the daemon's memory."""
    imu: bool = True
    """Also publish each frame's IMU features (``<subject>/imu``)."""
    meta_interval_s: float = 1.0
    """Seconds between periodic ``meta`` and ``status`` messages."""


@dataclass
class RecordConfig:
    """``[record]``: the session's raw sensor samples, to an append-only file."""

    enabled: bool = False
    """Record from start-up (otherwise the control channel's ``record-start``)."""
    directory: str = "recordings"
    """Where recordings go (``<subject>-<UTC time>-<session>.gcr``); relative to the working directory."""
    fsync_interval_s: float = 1.0
    """At most this many seconds of samples can be lost to a power cut."""


@dataclass
class ControlConfig:
    """``[control]``: the control channel (ZeroMQ REP: status, heading reset,
    recording, model reload)."""

    bind: str = "tcp://127.0.0.1:5556"
    """Endpoint of the REP socket ("" turns the channel off). Localhost by default:
    open it to the LAN only with ``[curve]`` on."""


@dataclass
class CurveConfig:
    """``[curve]``: ZeroMQ CURVE encryption and authentication of publishing and control."""

    server_secret_key: str = ""
    """The daemon's secret key file (``gaitcast keys`` / ``zmq.auth.create_certificates``); "" = CURVE off."""
    authorized_clients: str = ""
    """Folder of the public key files of the clients allowed in (required with CURVE on)."""


@dataclass
class DaemonConfig:
    """The whole file. Top-level keys: ``subject``; tables ``[sensor]``,
    ``[model]``, ``[publish]``, ``[runtime]`` (the reconstructor's settings,
    :class:`gaitcast.models.runtime.RuntimeConfig`), ``[record]``, ``[control]``,
    ``[curve]``."""

    subject: str = "ped01"
    """Subject id in topics (``gaitcast/<subject>/pose``): 1-64 of A-Z a-z 0-9 _ . -"""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    publish: PublishConfig = field(default_factory=PublishConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    curve: CurveConfig = field(default_factory=CurveConfig)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (what ``--check-config`` prints)."""
        return dataclasses.asdict(self)


def _describe(kind: Any) -> str:
    return getattr(kind, "__name__", str(kind)).replace("NoneType", "none")


def _convert(value: Any, kind: Any, where: str) -> Any:
    """``value`` checked against the annotation ``kind`` (str, int, float, bool,
    list[str], X | None, a dataclass)."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(kind)
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(value, option, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: bad value")
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        (item,) = typing.get_args(kind)
        return [_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(kind):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return _build(kind, value, where)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported setting type {_describe(kind)}")


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in known:
            raise ConfigError(f"{path}: unknown key (known here: {', '.join(sorted(known))})")
        kwargs[key] = _convert(value, hints[key], path)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where or 'config'}: {e}") from None


def load_config(path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None) -> DaemonConfig:
    """The configuration of ``path`` (defaults when None) with ``overrides``
    applied (dotted keys: ``{"sensor.url": "/dev/ttyACM1"}``), validated.

    Raises
    ------
    ConfigError
        The file is missing or not TOML, a key is unknown, or a value is invalid.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such config file") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML: {e}") from None
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    for dotted, value in (overrides or {}).items():
        node = data
        *tables, key = dotted.split(".")
        for t in tables:
            node = node.setdefault(t, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{path}: {t}: expected a table, got {type(node).__name__} (overriding {dotted})")
        node[key] = value
    where = str(path) if path is not None else "config"
    try:
        config = _build(DaemonConfig, data, "")
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    try:
        check_subject(config.subject)
    except ProtocolError as e:
        raise ConfigError(f"{where}: subject: {e}") from None
    if not 1.0 <= config.sensor.rate_hz <= 1000.0:
        raise ConfigError(f"{where}: sensor.rate_hz {config.sensor.rate_hz}: a 3-Space streams at 1 to 1000 Hz")
    if config.sensor.firmware not in FIRMWARE_CHOICES:
        raise ConfigError(f"{where}: sensor.firmware {config.sensor.firmware!r}: one of {', '.join(FIRMWARE_CHOICES)}")
    if not config.publish.bind:
        raise ConfigError(f"{where}: publish.bind: at least one endpoint")
    for i, endpoint in enumerate(config.publish.bind):
        if "://" not in endpoint:
            raise ConfigError(f"{where}: publish.bind[{i}] {endpoint!r}: expected a ZeroMQ endpoint like tcp://127.0.0.1:5555")
    if bool(config.curve.server_secret_key) != bool(config.curve.authorized_clients):
        raise ConfigError(f"{where}: curve: set both server_secret_key and authorized_clients (or neither: CURVE off)")
    if config.publish.send_hwm < 1 or config.publish.meta_interval_s <= 0:
        raise ConfigError(f"{where}: publish.send_hwm must be >= 1 and publish.meta_interval_s > 0")
    return config


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def to_toml(config: DaemonConfig) -> str:
    """``config`` as TOML that :func:`load_config` reads back to the same config
    (keys that are None, which TOML cannot write, are left out: a config read from
    TOML holds None only where that is the key's default)."""
    lines = []
    tables = []
    for key, value in config.as_dict().items():
        if isinstance(value, dict):
            tables.append((key, value))
        elif value is not None:
            lines.append(f"{key} = {_toml_value(value)}")
    for name, table in tables:
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"
