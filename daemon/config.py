"""The daemon's configuration: one TOML file, validated strictly, plus a few
command-line overrides.

Unknown keys and wrong types are errors that name the key path
(``publish.bind[1]: expected a string``); every mistake of a file is reported at
once, one line each, in one :class:`ConfigError` (exit 78, which the systemd unit
does not restart on). :func:`check_resources` goes on to what start-up would
refuse, without taking anything (``--check-config``). An example with every key
and its default: ``deploy/gaitcast.example.toml`` (:func:`example_toml` writes it).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from gaitcast.errors import ConfigError, ProtocolError
from gaitcast.models.runtime.reconstructor import RuntimeConfig
from gaitcast.protocol.tss3 import FIRMWARE_CHOICES
from gaitcast.protocol.vmc import parse_target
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
    """``[control]``: the control channel (ZeroMQ ROUTER: status, heading reset,
    recording, model reload)."""

    bind: str = "tcp://127.0.0.1:5556"
    """Endpoint of the ROUTER socket ("" turns the channel off). Localhost by default:
    open it to the LAN only with ``[curve]`` on."""


@dataclass
class CurveConfig:
    """``[curve]``: ZeroMQ CURVE encryption and authentication of publishing and control."""

    server_secret_key: str = ""
    """The daemon's secret key file (``gaitcast keys`` / ``zmq.auth.create_certificates``); "" = CURVE off."""
    authorized_clients: str = ""
    """Folder of the public key files of the clients allowed in (required with CURVE on)."""


@dataclass
class VmcConfig:
    """``[vmc]``: also send the poses as VMC (OSC over UDP) to a game engine or
    avatar app, as ``gaitcast vmc`` does, without a second process."""

    to: list[str] = field(default_factory=list)
    """``HOST:PORT`` receivers (VMC's port is 39539); empty: off."""


@dataclass
class DaemonConfig:
    """The whole file. Top-level keys: ``subject``; tables ``[sensor]``,
    ``[model]``, ``[publish]``, ``[runtime]`` (the reconstructor's settings,
    :class:`gaitcast.models.runtime.reconstructor.RuntimeConfig`), ``[record]``, ``[control]``,
    ``[curve]``, ``[vmc]``."""

    subject: str = "ped01"
    """Subject id in topics (``gaitcast/<subject>/pose``): 1-64 of A-Z a-z 0-9 _ . -"""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    publish: PublishConfig = field(default_factory=PublishConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    curve: CurveConfig = field(default_factory=CurveConfig)
    vmc: VmcConfig = field(default_factory=VmcConfig)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (what ``--check-config`` prints)."""
        return dataclasses.asdict(self)


def _describe(kind: Any) -> str:
    return getattr(kind, "__name__", str(kind)).replace("NoneType", "none")


_BAD = object()
"""What :func:`_convert` returns for a value it refused (the mistake is recorded)."""


def _convert(value: Any, kind: Any, where: str, mistakes: list[str]) -> Any:
    """``value`` checked against the annotation ``kind`` (str, int, float, bool,
    list[str], X | None, a dataclass); a refused value appends its mistakes (one
    line each, starting with the key path) and returns ``_BAD``."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        first: list[str] = []
        for option in typing.get_args(kind):
            if option is type(None):
                continue
            tried: list[str] = []
            converted = _convert(value, option, where, tried)
            if not tried:
                return converted
            first = first or tried
        mistakes.extend(first or [f"{where}: bad value"])
        return _BAD
    if origin is list:
        if not isinstance(value, list):
            mistakes.append(f"{where}: expected a list, got {type(value).__name__}")
            return _BAD
        (item,) = typing.get_args(kind)
        items = [_convert(v, item, f"{where}[{i}]", mistakes) for i, v in enumerate(value)]
        return _BAD if any(v is _BAD for v in items) else items
    if dataclasses.is_dataclass(kind):
        if not isinstance(value, dict):
            mistakes.append(f"{where}: expected a table, got {type(value).__name__}")
            return _BAD
        return _build(kind, value, where, mistakes)
    if kind is bool:
        if isinstance(value, bool):
            return value
        mistakes.append(f"{where}: expected true or false, got {value!r}")
    elif kind is int:
        if not isinstance(value, bool) and isinstance(value, int):
            return value
        mistakes.append(f"{where}: expected an integer, got {value!r}")
    elif kind is float:
        if not isinstance(value, bool) and isinstance(value, (int, float)):
            return float(value)
        mistakes.append(f"{where}: expected a number, got {value!r}")
    elif kind is str:
        if isinstance(value, str):
            return value
        mistakes.append(f"{where}: expected a string, got {value!r}")
    else:
        mistakes.append(f"{where}: unsupported setting type {_describe(kind)}")
    return _BAD


def _build(cls: type, data: dict[str, Any], where: str, mistakes: list[str]) -> Any:
    """``cls`` from the table ``data``; keys with mistakes keep their defaults so
    the rest is still checked."""
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in known:
            mistakes.append(f"{path}: unknown key (known here: {', '.join(sorted(known))})")
            continue
        converted = _convert(value, hints[key], path, mistakes)
        if converted is not _BAD:
            kwargs[key] = converted
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        whole = str(e)
    # The class's own checks (RuntimeConfig's) stop at the first bad value: try each
    # key alone to name every bad one, and its key path.
    bad = {}
    for key, value in kwargs.items():
        try:
            cls(**{key: value})
        except (TypeError, ValueError) as e:
            bad[key] = str(e)
    for key, problem in bad.items():
        mistakes.append(f"{where}.{key}: {problem}" if where else f"{key}: {problem}")
    if not bad:  # only the combination is refused
        mistakes.append(f"{where or 'config'}: {whole}")
    try:
        return cls(**{k: v for k, v in kwargs.items() if k not in bad})
    except (TypeError, ValueError):
        return cls()


def load_config(path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None) -> DaemonConfig:
    """The configuration of ``path`` (defaults when None) with ``overrides``
    applied (dotted keys: ``{"sensor.url": "/dev/ttyACM1"}``), validated.

    Raises
    ------
    ConfigError
        The file is missing or not TOML, or has mistakes: unknown keys, wrong
        types, invalid values (endpoints included, :func:`endpoint_problem`), every
        one of them, one line each naming the file and the key path.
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
    where = str(path) if path is not None else "config"
    mistakes: list[str] = []
    for dotted, value in (overrides or {}).items():
        node = data
        *tables, key = dotted.split(".")
        for t in tables:
            node = node.setdefault(t, {})
            if not isinstance(node, dict):
                mistakes.append(f"{t}: expected a table, got {type(node).__name__} (overriding {dotted})")
                break
        else:
            node[key] = value
    config = _build(DaemonConfig, data, "", mistakes)
    mistakes += value_mistakes(config)
    if mistakes:
        raise ConfigError("\n".join(f"{where}: {m}" for m in mistakes))
    return config


def value_mistakes(config: DaemonConfig) -> list[str]:
    """What is wrong with the values of a well-typed ``config``, one line per
    mistake, each starting with its key path ([] if nothing)."""
    mistakes = []
    try:
        check_subject(config.subject)
    except ProtocolError as e:
        mistakes.append(f"subject: {e}")
    if not 1.0 <= config.sensor.rate_hz <= 1000.0:
        mistakes.append(f"sensor.rate_hz {config.sensor.rate_hz}: a 3-Space streams at 1 to 1000 Hz")
    if config.sensor.firmware not in FIRMWARE_CHOICES:
        mistakes.append(f"sensor.firmware {config.sensor.firmware!r}: one of {', '.join(FIRMWARE_CHOICES)}")
    if not config.publish.bind:
        mistakes.append("publish.bind: at least one endpoint")
    for key, endpoint in _endpoints(config):
        problem = endpoint_problem(endpoint)
        if problem:
            mistakes.append(f"{key} {endpoint!r}: {problem}")
    if bool(config.curve.server_secret_key) != bool(config.curve.authorized_clients):
        mistakes.append("curve: set both server_secret_key and authorized_clients (or neither: CURVE off)")
    if config.publish.send_hwm < 1:
        mistakes.append("publish.send_hwm must be >= 1")
    if config.publish.meta_interval_s <= 0:
        mistakes.append("publish.meta_interval_s must be > 0")
    for i, receiver in enumerate(config.vmc.to):
        try:
            parse_target(receiver)
        except ValueError as e:
            mistakes.append(f"vmc.to[{i}] {e}")
    return mistakes


BIND_TRANSPORTS = ("tcp", "ipc", "inproc")
"""The ZeroMQ transports the daemon's sockets bind (``ipc`` where libzmq has it):
``udp`` is RADIO/DISH only, ``pgm``/``epgm``/``ws`` are not built into this pyzmq
or not for XPUB and ROUTER."""

_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_IPC_PATH_MAX = 107  # sockaddr_un.sun_path holds 108 bytes with the terminating NUL


def endpoint_problem(endpoint: str) -> str | None:
    """Why the daemon could not bind the ZeroMQ ``endpoint``, as far as its text
    tells (None if it can): transport, then address syntax. Needs no socket: a
    running daemon may hold the port.

    libzmq itself lets some through that it then binds wrongly or never: a port
    above 65535 or negative is taken modulo 65536 (``tcp://127.0.0.1:99999``
    binds some other port), and an IPv6 address, with IPv6 off on gaitcast's
    sockets, fails as "no such device", which start-up retries as an interface
    not up yet.
    """
    transport, sep, address = endpoint.partition("://")
    if not sep:
        return "expected a ZeroMQ endpoint like tcp://127.0.0.1:5555"
    import zmq

    supported = [t for t in BIND_TRANSPORTS if t != "ipc" or zmq.has("ipc")]
    if transport not in supported:
        return f"transport {transport!r} cannot be bound by the daemon: one of {', '.join(supported)} (tcp://HOST:PORT)"
    if transport in ("ipc", "inproc"):
        if not address:
            return f"expected {transport}://NAME" if transport == "inproc" else "expected ipc://PATH (ipc://* picks one)"
        if transport == "ipc" and len(address.encode()) > _IPC_PATH_MAX:
            return f"the ipc path is longer than {_IPC_PATH_MAX} bytes"
        return None
    host, colon, port = address.rpartition(":")
    if not colon or not host:
        return "expected tcp://HOST:PORT (PORT a number, or * for a free one)"
    if port != "*" and not (port.isdigit() and str(int(port)) == port and int(port) <= 65535):
        return f"port {port!r}: 0 to 65535, or * (0 and * pick a free one)"
    if host.startswith("[") or ":" in host:
        return "IPv6 is not enabled on gaitcast's sockets: an IPv4 address, a host or interface name, or *"
    if host == "*":
        return None
    if host.replace(".", "").isdigit():
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"host {host!r} is not an IPv4 address"
        return None
    if not _NAME.fullmatch(host):
        return f"host {host!r}: an IPv4 address, a host or interface name (letters, digits, . _ -), or *"
    return None


def check_resources(config: DaemonConfig, where: str = "config") -> None:
    """What start-up would refuse beyond :func:`load_config`, checked without
    taking anything (no socket bound, no sensor opened: a running daemon holds
    them): the model loads and is valid, the CURVE key file and client folder are
    readable, the folders of ``ipc`` endpoints exist, and with ``[record] enabled``
    the recording folder can be created. The endpoints' text was checked by
    :func:`load_config`; whether a port is free, an interface up or the sensor
    there is only known at start-up.

    Raises
    ------
    ConfigError
        One line per problem, each naming ``where`` and the key path.
    """
    from gaitcast.errors import ModelError
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.motion.samples import resolve_model
    from gaitcast.models.runtime.network import members_of
    from gaitcast.models.runtime.reconstructor import resolve_estimator
    from gaitcast.models.sensor.features import ImuFeatureConfig

    mistakes = []
    try:
        model = HierarchicalModel.load(resolve_model(config.model.path))
    except (ConfigError, ModelError) as e:
        mistakes.append(f"model.path: {e}")
    else:
        try:
            estimator = resolve_estimator(model, config.runtime.estimator)
        except ModelError as e:
            mistakes.append(f"runtime.estimator: {config.runtime.estimator!r} with the model {config.model.path}: {e}")
        else:
            held = members_of(model.arrays)
            if estimator == "learned" and config.runtime.members > held:
                mistakes.append(f"runtime.members: {config.runtime.members} with the model {config.model.path}, whose learned estimator has {held}")
        try:
            ImuFeatureConfig.of_meta(model.meta).prefilter(3, config.sensor.rate_hz)
        except ValueError as e:
            mistakes.append(f"sensor.rate_hz {config.sensor.rate_hz:g}: the model {config.model.path}'s anti-alias filter: {e}")
    curve = config.curve
    if curve.server_secret_key:
        import zmq

        from gaitcast.protocol.security import load_keypair

        if not zmq.has("curve"):
            mistakes.append("curve: this libzmq has no CURVE support")
        try:
            load_keypair(curve.server_secret_key, need_secret=True)
        except ConfigError as e:
            mistakes.append(f"curve.server_secret_key: {e}")
    if curve.authorized_clients and not (os.path.isdir(curve.authorized_clients) and os.access(curve.authorized_clients, os.R_OK | os.X_OK)):
        mistakes.append(f"curve.authorized_clients {curve.authorized_clients!r}: not a readable folder of client public keys")
    for key, endpoint in _endpoints(config):
        if endpoint.startswith("ipc://") and endpoint != "ipc://*" and not endpoint.startswith("ipc://@"):
            problem = _creatable_problem(os.path.dirname(endpoint[len("ipc://"):]) or ".", create=False)
            if problem:
                mistakes.append(f"{key} {endpoint!r}: {problem}")
    if config.record.enabled:
        problem = _creatable_problem(config.record.directory)
        if problem:
            mistakes.append(f"record.directory {config.record.directory!r}: {problem}")
    if mistakes:
        raise ConfigError("\n".join(f"{where}: {m}" for m in mistakes))


def _endpoints(config: DaemonConfig) -> list[tuple[str, str]]:
    """(key path, endpoint) of every socket the daemon binds."""
    out = [(f"publish.bind[{i}]", e) for i, e in enumerate(config.publish.bind)]
    return out + ([("control.bind", config.control.bind)] if config.control.bind else [])


def _creatable_problem(folder: str, create: bool = True) -> str | None:
    """Why files cannot be made in ``folder`` (or, with ``create``, in the folder
    made there), None if they can; creates nothing."""
    path = os.path.abspath(folder)
    missing = []
    while not os.path.exists(path):
        if not create:
            return f"folder {path} does not exist"
        missing.append(path)
        path = os.path.dirname(path)
    if not os.path.isdir(path):
        return f"{path} is not a folder"
    if not os.access(path, os.W_OK | os.X_OK):
        return f"folder {path} is not writable" + (f" (to create {missing[0]})" if missing else "")
    return None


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
