"""Configuration: the shipped default, and a clear ConfigError for every kind of bad field."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cycle.estimator import EstimatorSettings
from hil.cycle.servo import ServoGains
from hil.service.config import DEFAULT_CONFIG, ConfigError, load_config, parse_config
from hil.service.mcap_log import LogSettings
from hil.service.telemetry import TelemetrySettings

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "service.toml"
    p.write_text(text)
    return p


def test_shipped_default_is_safe() -> None:
    c = load_config()
    assert c.source == DEFAULT_CONFIG
    assert c.bus.interface == "virtual" and not c.bus.receive_own_messages
    assert c.control.arm is False and c.control.allow_overrun is False  # a rate that does not hold never arms
    assert c.telemetry.listen == ("tcp/127.0.0.1:7447",) and c.telemetry.connect == ()
    assert isinstance(c.telemetry, TelemetrySettings) and isinstance(c.logging, LogSettings)
    assert c.servo == ServoGains()  # the file restates the documented defaults, it does not fork them
    assert c.estimator == EstimatorSettings()
    assert c.control.energy_comparison is True  # the service publishes the saving live (hil.service.path_energy)


def test_every_field_of_the_default_file_is_documented() -> None:
    lines = DEFAULT_CONFIG.read_text().splitlines()
    for before, line in zip(["#", *lines], lines, strict=False):
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            assert "#" in line or before.lstrip().startswith("#"), f"undocumented: {line}"


def test_empty_file_gives_all_defaults(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, ""))
    assert c.control.rate_hz == 1000.0 and c.trajectory.kind == "table8"


def test_values_map_onto_the_owning_classes(tmp_path: Path) -> None:
    traj = tmp_path / "foot.csv"
    traj.write_text("0,0,-0.6\n")
    c = load_config(write(tmp_path, """
[bus]
interface = "socketcan"
channel = "vcan0"
bitrate = 500000
[control]
rate_hz = 2000
arm = true
invalid_burst = { count = 9, window_s = 0.5 }
mode = "exact"
[servo]
kp = 12
ki = 2.5
[estimator]
quantum = 1e-6
gate = 16
[trajectory]
kind = "file"
path = "foot.csv"
loop = false
[logging]
dir = "/var/log/eiknn"
queue = 100
[telemetry]
rate_hz = 10
queue = 7
connect = ["tcp/127.0.0.1:7448"]
"""))
    assert c.bus.channel == "vcan0" and c.bus.bitrate == 500000
    assert c.control.period == 0.0005 and c.lifecycle.invalid_count == 9 and c.lifecycle.invalid_window_s == 0.5
    assert c.servo.kp == 12.0 and c.servo.ki == 2.5 and c.estimator.quantum == 1e-6 and c.estimator.gate == 16.0
    assert c.trajectory.path == traj and not c.trajectory.loop
    assert c.logging.dir == Path("/var/log/eiknn") and c.logging.queue_size == 100
    assert c.telemetry.queue_size == 7 and c.telemetry.rate_hz == 10.0


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ('[telemetry]\nrate_hz = 0', ["telemetry.rate_hz", "0", "[0.1, 1000]"]),
        ('[telemetry]\nrate_hz = "fast"', ["telemetry.rate_hz", "'fast'", "a number"]),
        ('[control]\nrate_hz = 10000', ["control.rate_hz", "10000", "[5, 5000]"]),
        ('[control]\nrate_hz = nan', ["control.rate_hz", "nan"]),
        ('[control]\narm = "yes"', ["control.arm", "'yes'", "true or false"]),
        ('[control]\nstale_periods = 2.5', ["control.stale_periods", "2.5", "an integer"]),
        ('[control]\nstale_periods = true', ["control.stale_periods", "True", "an integer"]),
        ('[control]\nmode = "ik"', ["control.mode", "'ik'", '"exact", "network"']),
        ('[control]\nenergy_comparison = 1', ["control.energy_comparison", "1", "true or false"]),
        ('[control]\ninvalid_burst = { count = 0, window_s = 0.1 }', ["control.invalid_burst.count", "0"]),
        ('[control]\ninvalid_burst = { count = 3, window = 0.1 }', ["control.invalid_burst.window", "window_s"]),
        ('[bus]\ninterface = "socketcann"', ["bus.interface", "'socketcann'", "socketcan", "virtual"]),
        ('[bus]\nchannel = ""', ["bus.channel", "channel name"]),
        ('[bus]\nbitrate = -1', ["bus.bitrate", "-1", "> 0"]),
        ('[bus]\ninterface = "udp_multicast"\nchannel = "can0"', ["bus.channel", "239."]),
        ('[servo]\nkp = -1', ["servo.kp", "-1", "≥ 0"]),
        ('[servo]\nff = 3', ["servo.ff", "[0, 2]"]),
        ('[servo]\nkp = 50\n[control]\nrate_hz = 20', ["servo.kp", "control.rate_hz", "kp < rate_hz"]),
        ('[estimator]\ngate = 0', ["estimator.gate", "> 0"]),
        ('[estimator]\nreinit_after = 0', ["estimator.reinit_after", "≥ 1"]),
        ('[estimator]\nmax_age_s = 0.1\n[control]\nrate_hz = 5\n[servo]\nkp = 1',
         ["estimator.max_age_s", "one control period"]),
        ('[trajectory]\nkind = "circle"', ["trajectory.kind", "'circle'", '"table8"', '"file"']),
        ('[trajectory]\nkind = "table8"\nstart = [0.1]', ["trajectory.start", "[x, y]"]),
        ('[trajectory]\nkind = "table8"\nseed = 3', ["trajectory.seed", 'kind = "table8"']),
        ('[trajectory]\nkind = "random"\nseed = -3', ["trajectory.seed", "≥ 0"]),
        ('[trajectory]\nkind = "file"', ["trajectory.path", "required"]),
        ('[trajectory]\nkind = "file"\npath = "nope.csv"', ["trajectory.path", "no such file"]),
        ('[trajectory]\nloop = 1', ["trajectory.loop", "true or false"]),
        ('[model]\npath = "missing.npz"', ["model.path", "no such file", "shipped model"]),
        ('[model]\npath = 3', ["model.path", "path"]),
        ('[logging]\nchunk_size = 0', ["logging.chunk_size", "> 0"]),
        ('[logging]\ncompression = "gzip"', ["logging.compression", '"zstd"']),
        ('[telemetry]\nlisten = "tcp/127.0.0.1:7447"', ["telemetry.listen", "list of strings"]),
        ('[telemetry]\nconnect = ["127.0.0.1:7447"]', ["telemetry.connect", "tcp/127.0.0.1:7447"]),
        ('[telemetry]\nkey_prefix = "eiknn/*"', ["telemetry.key_prefix", "wildcards"]),
        ('[telemetry]\nmode = "broker"', ["telemetry.mode", '"peer"']),
        ('[servo]\nkpp = 3', ["servo.kpp", "unknown", "did you mean servo.kp?"]),
        ('[telemetry]\nrate = 3', ["telemetry.rate", "did you mean telemetry.rate_hz?"]),
        ('[telemtry]\nrate_hz = 3', ["[telemtry]", "unknown section", "did you mean [telemetry]?"]),
        ("servo = 3", ["[servo]", "table"]),
    ],
)
def test_bad_field_names_the_field_value_and_what_is_allowed(tmp_path: Path, text: str, fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text))
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"not found .*default\.toml"):
        load_config(tmp_path / "absent.toml")


def test_toml_syntax_error_gives_the_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"TOML syntax error.*line 3"):
        load_config(write(tmp_path, "[control]\nrate_hz = 100\narm = \n"))


def test_not_utf8(tmp_path: Path) -> None:
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[control]")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(p)


def test_parse_config_resolves_input_paths_against_base(tmp_path: Path) -> None:
    (tmp_path / "m.npz").write_bytes(b"")
    c = parse_config({"model": {"path": "m.npz"}, "telemetry": {"config_file": "z.json5"}}, base=tmp_path)
    assert c.model.path == tmp_path / "m.npz"
    assert c.telemetry.config_file == tmp_path / "z.json5"
