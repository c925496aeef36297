"""Config: defaults are the paper's, files override, every invalid value names its key."""

from __future__ import annotations

import math
import shutil
import tomllib
from pathlib import Path

import pytest

from host.daemon.config import config_from_dict, load_config, parse_hostport
from host.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]


def test_defaults_are_the_papers_three_beacons():
    cfg = load_config()
    assert [b.address for b in cfg.beacons] == [1, 2, 3]
    assert [b.position for b in cfg.beacons] == [(-3.0, -3.0), (0.0, 0.0), (3.0, -3.0)]
    assert cfg.grid_unit_m == pytest.approx(0.23)
    assert cfg.server.listen == "127.0.0.1:4747"
    assert cfg.server.unix_mode == 0o660


def test_example_file_is_valid_and_matches_defaults():
    path = REPO / "optiloc.example.toml"
    cfg = load_config(path)
    assert cfg == load_config()  # the example documents the defaults, value for value


def test_file_values_and_overrides(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("""
grid_unit_m = 0.1
[bus]
url = "/dev/ttyAMA0"
rate_hz = 20
timeout_ms = 15
[[beacons]]
address = 7
position = [0, 0]
heading_deg = 90
sigma_deg = 0.5
[[beacons]]
address = 9
position = [4, 0]
[estimator]
method = "bearing-filter"
q = 0.1
R = [[0.01, 0.0], [0.0, 0.02]]
[estimator.options]
gate = 9.0
""")
    cfg = load_config(p, {"bus.rate_hz": 40.0, "server.listen": "0.0.0.0:5000"})
    assert cfg.grid_unit_m == 0.1
    assert cfg.bus.url == "/dev/ttyAMA0"
    assert cfg.bus.rate_hz == 40.0
    assert cfg.bus.timeout_s == pytest.approx(0.015)
    assert cfg.server.listen == "0.0.0.0:5000"
    assert [b.address for b in cfg.beacons] == [7, 9]
    assert cfg.beacons[0].heading_rad == pytest.approx(math.pi / 2)
    assert cfg.beacons[0].sigma_rad == pytest.approx(math.radians(0.5))
    assert cfg.beacons[1].sigma_rad == pytest.approx(math.radians(1.0))
    assert cfg.estimator.method == "bearing-filter"
    assert cfg.estimator.R == ((0.01, 0.0), (0.0, 0.02))
    assert cfg.estimator.options == {"gate": 9.0}


@pytest.mark.parametrize("doc, key", [
    ({"bus": {"rate_hz": 0}}, "bus.rate_hz"),
    ({"bus": {"rate_hz": "fast"}}, "bus.rate_hz"),
    ({"bus": {"retries": -1}}, "bus.retries"),
    ({"bus": {"offline_after_s": -0.1}}, "bus.offline_after_s"),
    ({"bus": {"baud": 1.5}}, "bus.baud"),
    ({"bus": {"url": ""}}, "bus.url"),
    ({"bus": {"speed": 3}}, "bus.speed"),
    ({"bus": {"reprobe_min_s": 2, "reprobe_max_s": 1}}, "bus.reprobe_max_s"),
    ({"bus": 3}, "bus"),
    ({"estimator": {"method": "magic"}}, "estimator.method"),
    ({"estimator": {"publish": "often"}}, "estimator.publish"),
    ({"estimator": {"publish": 1}}, "estimator.publish"),
    ({"estimator": {"R": [[1, 2], [3, 4]]}}, "estimator.R"),
    ({"estimator": {"R": [1, 2]}}, "estimator.R"),
    ({"server": {"listen": "localhost"}}, "server.listen"),
    ({"server": {"listen": "127.0.0.1:99999"}}, "server.listen"),
    ({"server": {"unix_mode": "rw"}}, "server.unix_mode"),
    ({"server": {"listen": "", "unix": ""}}, "server.listen"),
    ({"server": {"queue_max": 0}}, "server.queue_max"),
    ({"log_level": "loud"}, "log_level"),
    ({"estimator": {"max_age_s": 0.01}}, "estimator.max_age_s"),
    ({"estimator": {"reset_after_s": 0.5}}, "estimator.reset_after_s"),
    ({"colour": "red"}, "colour"),
    ({"beacons": []}, "beacons"),
    ({"beacons": [{"address": 1, "position": [0, 0]}]}, "beacons"),
    ({"beacons": [{"address": 1, "position": [0, 0]}, {"address": 1, "position": [1, 0]}]},
     "beacons[1].address"),
    ({"beacons": [{"address": 0, "position": [0, 0]}, {"address": 2, "position": [1, 0]}]},
     "beacons[0].address"),
    ({"beacons": [{"address": 1, "position": [0]}, {"address": 2, "position": [1, 0]}]},
     "beacons[0].position"),
    ({"beacons": [{"address": 1, "position": [0, 0], "sigma_deg": 0},
                  {"address": 2, "position": [1, 0]}]}, "beacons[0].sigma_deg"),
    ({"beacons": [{"address": 1, "position": [0, 0], "hue": 1},
                  {"address": 2, "position": [1, 0]}]}, "beacons[0].hue"),
    ({"beacons": [{"address": 1, "position": [0, 0]}, {"address": 2, "position": [0, 0]}]},
     "beacons"),
])
def test_invalid_values_name_their_key(doc, key):
    with pytest.raises(ConfigError) as info:
        config_from_dict(doc)
    assert info.value.key == key
    assert key in str(info.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\nurl = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_parse_hostport():
    assert parse_hostport("127.0.0.1:4747", "k") == ("127.0.0.1", 4747)
    assert parse_hostport("[::1]:80", "k") == ("::1", 80)
    with pytest.raises(ConfigError):
        parse_hostport(":80", "k")


def test_calibration_keys_are_accepted(tmp_path):
    """host-calibrate writes heading_deg, sigma_deg and estimator.options.R into this file."""
    p = tmp_path / "c.toml"
    shutil.copy(REPO / "optiloc.example.toml", p)
    doc = tomllib.loads(p.read_text())
    doc.setdefault("estimator", {}).setdefault("options", {})["R"] = [[0.02, 0.001],
                                                                       [0.001, 0.03]]
    cfg = config_from_dict(doc)
    assert cfg.estimator.options["R"] == ((0.02, 0.001), (0.001, 0.03))


def test_max_age_default_follows_a_slow_poll_rate():
    assert load_config().estimator.max_age_s == pytest.approx(0.15)
    assert load_config(None, {"bus.rate_hz": 5.0}).estimator.max_age_s == pytest.approx(0.5)


@pytest.mark.parametrize("doc, key", [
    # issue 12 #9: each was accepted before and broke the daemon at run time
    ({"estimator": {"options": {"r_fixed": [[-0.01, 0], [0, 0.01]]}}},
     "estimator.options.r_fixed"),
    ({"estimator": {"R": [[1e308, 0], [0, 1e308]]}}, "estimator.R"),
    ({"estimator": {"options": {"R": [[1e-300, 0], [0, 1e-300]]}}}, "estimator.options.R"),
    ({"estimator": {"options": {"q": -1}}}, "estimator.options.q"),
    ({"bus": {"rate_hz": 1e-300}}, "bus.rate_hz"),
    ({"bus": {"rate_hz": 1e9}}, "bus.rate_hz"),
    ({"bus": {"url": "/dev/ttyUSB0", "baud": 9600, "rate_hz": 50}}, "bus.rate_hz"),
    ({"server": {"unix_mode": " 0_6_6_0 "}}, "server.unix_mode"),
    ({"server": {"unix_mode": "0o660"}}, "server.unix_mode"),
    ({"server": {"unix_mode": "1777"}}, "server.unix_mode"),
    ({"server": {"heartbeat_s": 1e-300}}, "server.heartbeat_s"),
    ({"server": {"coalesce_s": -0.001}}, "server.coalesce_s"),
    ({"server": {"coalesce_s": 2.0}}, "server.coalesce_s"),
    ({"server": {"coalesce_s": "5ms"}}, "server.coalesce_s"),
    ({"server": {"drop_after_s": 1e-300}}, "server.drop_after_s"),
    ({"bus": {"reprobe_min_s": 1e-300}}, "bus.reprobe_min_s"),
    ({"bus": {"reopen_min_s": 1e-300}}, "bus.reopen_min_s"),
    ({"bus": {"sync_interval_s": 1e-9}}, "bus.sync_interval_s"),
    ({"grid_unit_m": 1e-300}, "grid_unit_m"),
    ({"beacons": [{"address": 1, "position": [1e308, 0]}, {"address": 2, "position": [1, 0]}]},
     "beacons[0].position"),
    ({"beacons": [{"address": 1, "position": [0, 0], "sigma_deg": 1e-300},
                  {"address": 2, "position": [1, 0]}]}, "beacons[0].sigma_deg"),
])
def test_out_of_range_values_are_refused(doc, key):
    with pytest.raises(ConfigError) as info:
        config_from_dict(doc)
    assert info.value.key == key
    assert key in str(info.value)


def test_bus_capacity_counts_only_a_paced_uart():
    # 3 beacons x 50 Hz fits 115200 baud; 5 do not; the loopback and sockets are not paced by it
    config_from_dict({"bus": {"url": "/dev/ttyAMA0", "rate_hz": 50}})
    five = [{"address": a, "position": [a, 0]} for a in range(1, 6)]
    with pytest.raises(ConfigError, match="at most"):
        config_from_dict({"bus": {"url": "/dev/ttyAMA0", "rate_hz": 50}, "beacons": five})
    config_from_dict({"bus": {"url": "socket://127.0.0.1:9", "rate_hz": 50}, "beacons": five})


def test_valid_modes_and_covariances_still_pass():
    cfg = config_from_dict({"server": {"unix_mode": "600"},
                            "estimator": {"options": {"r_fixed": [[0.02, 0.0], [0.0, 0.03]]}}})
    assert cfg.server.unix_mode == 0o600
    assert cfg.estimator.options["r_fixed"] == ((0.02, 0.0), (0.0, 0.03))


def test_config_file_size_is_capped(tmp_path):
    with pytest.raises(ConfigError, match="larger than") as info:
        load_config("/dev/zero")  # read without limit before: RSS +360 MB/s
    assert info.value.key == "--config"
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (2 << 20) + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        load_config(big)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(binary)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)  # a directory
