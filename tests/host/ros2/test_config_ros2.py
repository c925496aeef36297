"""The [ros2] and [live] config tables: defaults (off, loopback), ROS names, ROS_DOMAIN_ID."""

from __future__ import annotations

import pytest

from host.daemon.cli import main
from host.daemon.config import config_from_dict
from host.errors import ConfigError


def test_off_and_loopback_by_default(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    cfg = config_from_dict({})
    assert not cfg.ros2.enabled and cfg.ros2.localhost_only and cfg.ros2.domain_id == 0
    assert cfg.ros2.pose_topic == "optiloc/pose" and cfg.ros2.frame_id == "map"
    assert cfg.live.listen == ""


def test_domain_from_the_environment_unless_the_file_says(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert config_from_dict({}).ros2.domain_id == 42
    assert config_from_dict({"ros2": {"domain_id": 7}}).ros2.domain_id == 7


@pytest.mark.parametrize("env", ["x", "-1", "233", "1.5"])
def test_a_bad_ros_domain_id_is_named(monkeypatch, env):
    monkeypatch.setenv("ROS_DOMAIN_ID", env)
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID"):
        config_from_dict({})


@pytest.mark.parametrize("table,key", [
    ({"namespace": "site a"}, "ros2.namespace"),
    ({"namespace": "1site"}, "ros2.namespace"),
    ({"pose_topic": "optiloc//pose"}, "ros2.pose_topic"),
    ({"pose_topic": "optiloc/pose/"}, "ros2.pose_topic"),
    ({"odom_topic": "odom-1"}, "ros2.odom_topic"),
    ({"domain_id": 300}, "ros2.domain_id"),
    ({"enabled": "yes"}, "ros2.enabled"),
    ({"diagnostics_period_s": 0}, "ros2.diagnostics_period_s"),
    ({"colour": 1}, "ros2.colour"),
])
def test_bad_ros2_values_are_named(table, key):
    with pytest.raises(ConfigError) as e:
        config_from_dict({"ros2": table})
    assert e.value.key == key


@pytest.mark.parametrize("table,key", [({"listen": "8765"}, "live.listen"),
                                       ({"scene_rate_hz": 0}, "live.scene_rate_hz"),
                                       ({"what": 1}, "live.what")])
def test_bad_live_values_are_named(table, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict({"live": table})


def test_namespaces_and_names_that_are_fine():
    cfg = config_from_dict({"ros2": {"namespace": "/site_a/", "odom_topic": "/robot1/odom"}})
    assert cfg.ros2.namespace == "site_a" and cfg.ros2.odom_topic == "/robot1/odom"


def test_cli_bad_live_address_is_one_line(capsys):
    assert main(["--bus", "sim://", "--live", "nohost"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "live.listen" in err and "Traceback" not in err


def test_cli_live_port_alone_means_loopback():
    from host.daemon.cli import _live_address

    assert _live_address("8765") == "127.0.0.1:8765"
    assert _live_address("0.0.0.0:9000") == "0.0.0.0:9000"
    assert _live_address(None) is None


@pytest.mark.parametrize("module,flag,extra", [("cyclonedds", ["--ros2"], "ros2"),
                                               ("foxglove", ["--live", "0"], "live")])
def test_a_missing_extra_is_one_line_exit_2(module, flag, extra):
    import subprocess
    import sys

    code = (f"import sys; sys.modules[{module!r}] = None\n"
            "from host.daemon.cli import main\n"
            f"sys.exit(main(['--bus', 'sim://', '--unix', '', '--listen', '127.0.0.1:0', "
            f"*{flag!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"host-daemon: {flag[0]} needs the {extra} extra: "
                                f"pip install 'optiloc[{extra}]'")
