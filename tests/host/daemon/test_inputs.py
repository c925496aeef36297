"""Robot inputs (odometry, gyro): one path for the socket and Python, off unless configured,
every bad input one ERROR with the connection kept, late/future inputs counted not fused."""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from host.client import PoseClient, ServerError
from host.daemon.config import InputsConfig, ServerConfig, load_config
from host.daemon.fusion import Fusion
from host.daemon.inputs import (
    DISABLED,
    FUSED,
    FUTURE,
    TOO_OLD,
    GyroRate,
    InputError,
    Inputs,
    Odometry,
)
from host.daemon.server import PoseServer
from host.daemon.sinks import Sink
from host.errors import ConfigError

NOW = 1.7e9


class _Take:
    """A consumer that keeps what it is given (and can refuse, as a full history does)."""

    def __init__(self, accept: bool = True) -> None:
        self.got: list[object] = []
        self.accept = accept

    def odom(self, o: Odometry) -> bool:
        self.got.append(o)
        return self.accept

    def imu(self, g: GyroRate) -> bool:
        self.got.append(g)
        return self.accept


def _inputs(consumer=None, **cfg) -> Inputs:
    return Inputs(InputsConfig(enabled=True, **cfg), lambda: NOW, consumer)


def test_off_by_default_refuses_and_counts():
    take = _Take()
    inp = Inputs(InputsConfig(), lambda: NOW, take)
    assert inp.submit_odom(NOW, 0.5, 0.1) == DISABLED
    assert inp.submit_imu(NOW, 0.1) == DISABLED
    assert take.got == [] and inp.counts[DISABLED] == 2


def test_odom_and_imu_reach_the_consumer_with_their_noise():
    take = _Take()
    inp = _inputs(take, slip=0.02, v_sigma=0.005, w_sigma=0.004, gyro_sigma=0.003)
    assert inp.submit_odom(NOW - 0.05, 0.5, 0.2) == FUSED
    assert inp.submit_imu(NOW - 0.04, 0.21) == FUSED
    o, g = take.got
    assert isinstance(o, Odometry) and (o.t, o.v, o.w) == (NOW - 0.05, 0.5, 0.2)
    assert o.var_v == pytest.approx((0.02 * 0.5 + 0.005) ** 2)
    assert o.var_w == pytest.approx((0.02 * 0.2 + 0.004) ** 2)
    assert isinstance(g, GyroRate) and g.wz == 0.21 and g.var == pytest.approx(0.003**2)
    assert inp.counts["odom"] == 1 and inp.counts["imu"] == 1
    assert inp.info()["last_odom"] == pytest.approx(NOW - 0.05)


def test_wheel_speeds_need_the_track_and_give_v_and_w():
    take = _Take()
    with pytest.raises(InputError, match="inputs.track"):
        _inputs(take).submit_odom(NOW, left=0.4, right=0.6)
    inp = _inputs(take, track=0.5, slip=0.02, v_sigma=0.0)
    assert inp.submit_odom(NOW, left=0.4, right=0.6) == FUSED
    o = take.got[-1]
    assert o.v == pytest.approx(0.5) and o.w == pytest.approx(0.4)
    sl, sr = 0.02 * 0.4, 0.02 * 0.6
    assert o.var_v == pytest.approx((sl**2 + sr**2) / 4)
    assert o.var_w == pytest.approx((sl**2 + sr**2) / 0.25)
    assert o.cov_vw == pytest.approx((sr**2 - sl**2) / (2 * 0.5))


def test_future_and_too_old_are_counted_not_fused():
    take = _Take()
    inp = _inputs(take, lag_s=0.3, future_s=0.1)
    assert inp.submit_odom(NOW + 0.2, 0.5, 0.0) == FUTURE
    assert inp.submit_imu(NOW - 0.31, 0.0) == TOO_OLD
    assert inp.submit_odom(NOW - 0.29, 0.5, 0.0) == FUSED
    assert inp.submit_odom(NOW + 0.09, 0.5, 0.0) == FUSED
    assert inp.counts[FUTURE] == 1 and inp.counts[TOO_OLD] == 1 and len(take.got) == 2
    # the consumer's history can refuse one too (older than what it still holds)
    refuse = _inputs(_Take(accept=False))
    assert refuse.submit_odom(NOW, 0.5, 0.0) == TOO_OLD
    assert refuse.counts[TOO_OLD] == 1 and refuse.counts["odom"] == 0


@pytest.mark.parametrize("call, match", [
    (lambda i: i.submit_odom(NOW, math.nan, 0.0), "finite"),
    (lambda i: i.submit_odom(NOW, 0.5, math.inf), "finite"),
    (lambda i: i.submit_odom(math.nan, 0.5, 0.0), "finite"),
    (lambda i: i.submit_odom(NOW, "0.5", 0.0), "number"),
    (lambda i: i.submit_odom(NOW, True, 0.0), "number"),
    (lambda i: i.submit_odom(NOW, 0.5), "needs"),
    (lambda i: i.submit_odom(NOW, 0.5, 0.1, left=0.1, right=0.2), "either"),
    (lambda i: i.submit_odom(NOW, 5e3, 0.0), "beyond"),
    (lambda i: i.submit_imu(NOW, None), "number"),
    (lambda i: i.submit_json("ODOM", [1, 2]), "JSON object"),
    (lambda i: i.submit_json("ODOM", {"time": NOW, "v": 1, "w": 0, "x": 2}), "unknown field"),
    (lambda i: i.submit_json("ODOM", {"v": 1, "w": 0}), "time"),
    (lambda i: i.submit_json("IMU", {"time": NOW}), "wz"),
])
def test_malformed_inputs_are_one_clear_error(call, match):
    take = _Take()
    inp = _inputs(take)
    with pytest.raises(InputError, match=match):
        call(inp)
    assert take.got == [] and inp.counts["malformed"] == 1


def test_config_keys_are_checked():
    cfg = load_config(None, {"inputs.enabled": True, "inputs.track": 0.8, "inputs.lag_s": 0.2})
    assert cfg.inputs.enabled and cfg.inputs.track == 0.8 and cfg.inputs.lag_s == 0.2
    with pytest.raises(ConfigError, match="inputs.lag_s"):
        load_config(None, {"inputs.lag_s": -1})
    with pytest.raises(ConfigError, match="inputs.enabled"):
        load_config(None, {"inputs.enabled": "yes"})
    with pytest.raises(ConfigError, match="inputs.bogus"):
        load_config(None, {"inputs.bogus": 1})


# ---------------------------------------------------------------------------- over the socket

class _Poses(Sink):
    def __init__(self) -> None:
        self.poses: list = []
        self.inputs: list = []

    def pose(self, pose) -> None:
        self.poses.append(pose)

    def robot_input(self, inp) -> None:
        self.inputs.append(inp)


async def _server(tmp_path, enabled: bool):
    clock = {"t": NOW}
    cfg = load_config(None, {"inputs.enabled": enabled})
    sink = _Poses()
    fusion = Fusion(cfg, sink, lambda: clock["t"])
    inputs = Inputs(cfg.inputs, lambda: clock["t"], fusion)
    srv = PoseServer(ServerConfig(listen="127.0.0.1:0", unix=str(tmp_path / "s.sock")),
                     release="test", inputs=inputs)
    await srv.start()
    return srv, inputs, sink, clock


async def _lines(r: asyncio.StreamReader, n: int) -> list[dict]:
    return [json.loads(await asyncio.wait_for(r.readline(), 5)) for _ in range(n)]


async def test_socket_refuses_inputs_when_off(tmp_path):
    srv, inputs, sink, _ = await _server(tmp_path, enabled=False)
    host, port = srv.tcp_address
    r, w = await asyncio.open_connection(host, port)
    await _lines(r, 1)  # VERSION
    w.write(b'?ODOM={"time":1700000000.0,"v":0.5,"w":0.0};?INPUTS;\n')
    err, info = await _lines(r, 2)
    assert err["class"] == "ERROR" and "inputs.enabled" in err["message"]
    assert info["class"] == "INPUTS" and info["enabled"] is False and info["disabled"] == 1
    w.close()
    await srv.close()


async def test_socket_inputs_bad_ones_answered_good_ones_fused(tmp_path):
    srv, inputs, sink, clock = await _server(tmp_path, enabled=True)
    host, port = srv.tcp_address
    r, w = await asyncio.open_connection(host, port)
    await _lines(r, 1)
    t = NOW - 0.01
    w.write(f'?ODOM={{"time":{t!r},"v":0.5,"w":0.1}}\n'.encode())
    w.write(f'?IMU={{"time":{t!r},"wz":0.1}}\n'.encode())
    w.write(b'?ODOM={"time":1700000000.0,"v":"fast","w":0}\n')
    w.write(b'?ODOM={"time":1700000000.0,"v":1e999,"w":0}\n')  # JSON inf
    w.write(b'?IMU=[1,2]\n')
    w.write(b'?ODOM={"time":1700000000.0,"v":0.5\n')  # broken JSON
    w.write(f'?ODOM={{"time":{NOW + 5!r},"v":0.5,"w":0.1}}\n'.encode())  # future
    w.write(b"?INPUTS;\n")
    got = await _lines(r, 5)
    assert [g["class"] for g in got] == ["ERROR"] * 4 + ["INPUTS"]
    assert '"v" must be a number' in got[0]["message"]
    assert "finite" in got[1]["message"]
    assert "JSON object" in got[2]["message"]
    assert "bad JSON" in got[3]["message"]
    info = got[4]
    assert info["odom"] == 1 and info["imu"] == 1 and info["future"] == 1
    assert info["malformed"] == 3  # the broken JSON never reached the inputs
    assert [type(i).__name__ for i in sink.inputs] == ["Odometry", "GyroRate"]
    w.write(b"?POLL;\n")  # the connection is still up
    assert (await _lines(r, 1))[0]["class"] == "ERROR"  # no pose yet: no bearings
    w.close()
    await srv.close()


async def test_python_client_sends_inputs(tmp_path):
    srv, inputs, sink, clock = await _server(tmp_path, enabled=True)
    host, port = srv.tcp_address
    async with PoseClient(connect=f"{host}:{port}") as c:
        for k in range(10):
            await c.send_odom(NOW - 0.1 + k * 0.01, 0.5, 0.1)
            await c.send_imu(NOW - 0.1 + k * 0.01 + 0.002, 0.1)
        info = await c.inputs()
        assert info["odom"] == 10 and info["imu"] == 10
        with pytest.raises(ValueError, match="finite"):
            await c.send_odom(NOW, math.nan, 0.0)
        await c.send_odom(NOW, left=0.1, right=0.2)  # no track configured: an ERROR back
        with pytest.raises(ServerError, match="inputs.track"):
            await c.inputs()
    await srv.close()


async def test_inputs_cost_a_fraction_of_the_request_budget(tmp_path):
    """A robot at 100 Hz odometry + 100 Hz gyro stays inside the default 100 requests/s."""
    srv, inputs, sink, clock = await _server(tmp_path, enabled=True)
    host, port = srv.tcp_address
    r, w = await asyncio.open_connection(host, port)
    await _lines(r, 1)
    lines = []
    for k in range(400):  # 2 s worth, at once: within the 200 burst only at 0.2 each
        t = NOW - 0.2 + k * 5e-4
        lines.append(f'?ODOM={{"time":{t!r},"v":0.5,"w":0.1}}\n?IMU={{"time":{t!r},"wz":0.1}}\n')
    w.write("".join(lines).encode() + b"?INPUTS;\n")
    info = (await _lines(r, 1))[0]
    assert info["class"] == "INPUTS", info  # no budget ERROR came first
    assert info["odom"] + info["too_old"] == 400 and info["imu"] + info["too_old"] >= 400
    w.close()
    await srv.close()
