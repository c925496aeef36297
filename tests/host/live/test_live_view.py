"""The live Foxglove view: a headless WebSocket client (subprotocol foxglove.sdk.v1) sees the
scene's channels advertised, subscribes, and decodes poses and the scene; the --record file
carries the very same scene bytes; the shipped layout names the scene's topics."""

from __future__ import annotations

import asyncio
import json
import math
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from host.daemon.app import Daemon, DaemonSettings  # noqa: E402
from host.daemon.config import load_config  # noqa: E402
from host.live.scene import SCHEMAS, SceneSink, ellipse, node_state  # noqa: E402
from host.live.server import LiveServer  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


class _Tee:
    """An outlet keeping every (topic, data) the scene wrote."""

    def __init__(self) -> None:
        self.out: list[tuple[str, bytes]] = []

    def write_json(self, topic, schema_name, schema, t, data) -> None:
        self.out.append((topic, data))


def _cfg():
    return load_config(None, {"bus.url": "sim://?nodes=3&seed=2", "server.unix": "",
                              "server.listen": "127.0.0.1:0"})


@pytest.mark.timeout(120)
async def test_a_headless_client_sees_channels_subscribes_and_decodes_the_scene():
    cfg = _cfg()
    daemon = Daemon(DaemonSettings(config=cfg))
    server = LiveServer("127.0.0.1", 0, schemas=SCHEMAS)
    tee = _Tee()
    scene = SceneSink(cfg, [server, tee], nodes=daemon.nodes_info,
                      current=lambda: daemon.fusion.current(), now=daemon.clock.now)
    server.on_subscribe = scene.redraw
    poses: list = []

    class Keep:
        async def start(self): ...
        async def close(self): ...
        def pose(self, p): poses.append(p)
        def bearing(self, b): ...
        def wire(self, *a): ...
        def event(self, *a): ...

    for s in (server, scene, Keep()):
        daemon.sinks.add(s)
    got: dict[str, list] = {t: [] for t in SCHEMAS}
    try:
        await daemon.start()
        async with websockets.connect(f"ws://127.0.0.1:{server.port}",
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            info = json.loads(await ws.recv())
            assert info["op"] == "serverInfo"
            adv = json.loads(await ws.recv())
            assert adv["op"] == "advertise"
            chans = {c["topic"]: c for c in adv["channels"]}
            assert set(chans) == set(SCHEMAS)
            for topic, (name, _) in SCHEMAS.items():
                assert chans[topic]["schemaName"] == name
                assert chans[topic]["encoding"] == "json"
            subs = {i + 1: topic for i, topic in enumerate(sorted(chans))}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": chans[t]["id"]} for i, t in subs.items()]}))
            loop = asyncio.get_running_loop()
            t_end = loop.time() + 60
            need = {"/scene/pose", "/scene/robot", "/scene/rays", "/scene/map", "/health"}
            while loop.time() < t_end and not all(len(got[t]) >= 3 for t in need):
                try:
                    frame = await asyncio.wait_for(ws.recv(), 1.0)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 1:
                    _, sub_id, log_ns = struct.unpack_from("<BIQ", frame)
                    got[subs[sub_id]].append((log_ns, json.loads(frame[13:])))
    finally:
        await daemon.aclose()
    for t in ("/scene/pose", "/scene/robot", "/scene/rays", "/scene/map", "/health"):
        assert len(got[t]) >= 3, f"{t}: {len(got[t])} messages"
    # poses decode to what the daemon estimated (metres, map frame)
    g = cfg.grid_unit_m
    by_ns: dict[int, list] = {}
    for p in poses:  # two poses may share a time (a bearing older than the newest)
        by_ns.setdefault(round(p.time * 1e9), []).append((round(p.x * g, 4), round(p.y * g, 4)))
    for log_ns, m in got["/scene/pose"]:
        assert m["frame_id"] == "map"
        xy = (m["pose"]["position"]["x"], m["pose"]["position"]["y"])
        assert xy in by_ns[log_ns]  # metres, rounded to 0.1 mm
    # the map names every beacon where the config puts it
    ents = got["/scene/map"][-1][1]["entities"]
    assert {e["id"] for e in ents} == {f"beacon/{b.address}" for b in cfg.beacons}
    texts = {e["texts"][0]["text"] for e in ents}
    assert texts == {f"node {b.address}" for b in cfg.beacons}
    # the robot: an ellipse (flat sphere) at the pose
    robot = [e for _, m in got["/scene/robot"] for e in m["entities"] if e["id"] == "robot"]
    assert robot and all(len(e["spheres"]) == 1 for e in robot)
    # rays start at their beacon, coloured by state; health lists every node
    rays = [e for _, m in got["/scene/rays"] for e in m["entities"]]
    assert rays
    for e in rays:
        addr = int(e["id"].split("/")[1])
        b = cfg.beacon_index(addr)
        start = e["lines"][0]["points"][0]
        assert (start["x"], start["y"]) == pytest.approx(
            (cfg.beacons[b].position[0] * g, cfg.beacons[b].position[1] * g), abs=1e-4)
    health = got["/health"][-1][1]
    assert sorted(n["address"] for n in health["nodes"]) == [1, 2, 3]
    # what the client decoded is byte for byte what went to the recorder's outlet
    sent = {(t, d) for t, d in tee.out}
    assert sent  # and the live frames came from the same writes (same JSON text)
    for _, m in got["/scene/pose"][:5]:
        assert ("/scene/pose", json.dumps(m, separators=(",", ":")).encode()) in sent


async def test_record_carries_the_scene(tmp_path):
    mcap_reader = pytest.importorskip("mcap.reader")
    from host.record.writer import Recorder

    cfg = _cfg()
    path = tmp_path / "s.mcap"
    daemon = Daemon(DaemonSettings(config=cfg))
    rec = Recorder(path, {"grid_unit_m": cfg.grid_unit_m})
    tee = _Tee()
    scene = SceneSink(cfg, [rec, tee], nodes=daemon.nodes_info,
                      current=lambda: daemon.fusion.current(), now=daemon.clock.now)
    daemon.sinks.add(rec)
    daemon.sinks.add(scene)
    try:
        await daemon.start()
        loop = asyncio.get_running_loop()
        t_end = loop.time() + 60
        while loop.time() < t_end and scene.written["/scene/robot"] < 3:
            await asyncio.sleep(0.1)
    finally:
        await daemon.aclose()
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        recorded = [(ch.topic, schema.name, m.data) for schema, ch, m in reader.iter_messages()
                    if ch.topic in SCHEMAS]
    # the same messages, byte for byte (the reader orders them by log time, not write order)
    assert Counter((t, d) for t, _, d in recorded) == Counter(tee.out)
    assert {t for t, _, _ in recorded} >= {"/scene/map", "/scene/pose", "/scene/robot"}
    for t, name, _ in recorded:
        assert name == SCHEMAS[t][0]


def test_the_layout_opens_the_scene():
    layout = json.loads((ROOT / "foxglove" / "layout.json").read_text())
    text = json.dumps(layout)
    for topic in ("/scene/map", "/scene/rays", "/scene/robot", "/scene/pose", "/health",
                  "/log"):
        assert topic in text
    three_d = [v for k, v in layout["configById"].items() if k.startswith("3D!")]
    assert three_d and three_d[0]["followTf"] == "map"
    assert three_d[0]["cameraState"]["perspective"] is False  # the 2-D top view
    assert "layout" in layout


@pytest.mark.parametrize("seed", range(20))
def test_the_ellipse_matches_the_eigen_decomposition(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, 2))
    cov = a @ a.T + 1e-6 * np.eye(2)
    l1, l2, yaw = ellipse(cov.tolist())
    w, v = np.linalg.eigh(cov)
    assert l1 == pytest.approx(math.sqrt(5.991 * w[1]), rel=1e-9)
    assert l2 == pytest.approx(math.sqrt(5.991 * w[0]), rel=1e-6, abs=1e-9)
    major = v[:, 1]
    assert abs(math.cos(yaw) * major[0] + math.sin(yaw) * major[1]) == pytest.approx(1.0)


def test_a_bad_covariance_draws_no_ellipse():
    assert ellipse([[math.nan, 0], [0, 1]]) is None
    assert ellipse([[1, 2], [2, 1]]) is None  # not positive semi-definite
    assert ellipse("nonsense") is None


def test_node_states():
    assert node_state(None) == "offline"
    assert node_state({"online": False, "state": "TRACKING"}) == "offline"
    assert node_state({"online": True, "state": "TRACKING"}) == "tracking"
    assert node_state({"online": True, "state": "LOST"}) == "searching"


async def test_a_taken_port_is_one_oserror():
    a = LiveServer("127.0.0.1", 0)
    await a.start()
    try:
        b = LiveServer("127.0.0.1", a.port)
        with pytest.raises(OSError, match="--live"):
            await b.start()
    finally:
        await a.close()


class _Pose:
    reissue = False
    time = 1765900000.0
    x, y = 1.0, -1.0
    cov = ((0.01, 0.0, 0, 0), (0.0, 0.02, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))
    status, seq, method, age, beacons = "ok", 1, "mins-fixed", 0.01, (1, 2, 3)


@pytest.mark.timeout(60)
async def test_the_scene_encodes_only_what_a_viewer_subscribed_to():
    cfg = _cfg()
    server = LiveServer("127.0.0.1", 0, schemas=SCHEMAS)
    scene = SceneSink(cfg, [server], capture_log=False)
    await server.start()
    try:
        scene.pose(_Pose())
        scene.tick(_Pose.time)  # map, health, rays, robot, pose: nobody watches
        assert sum(scene.written.values()) == 0 and scene.skipped >= 4
        async with websockets.connect(f"ws://127.0.0.1:{server.port}",
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            await ws.recv()
            chans = {c["topic"]: c for c in json.loads(await ws.recv())["channels"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": chans["/scene/pose"]["id"]}]}))
            loop = asyncio.get_running_loop()
            t_end = loop.time() + 30
            while not server.wants("/scene/pose") and loop.time() < t_end:
                await asyncio.sleep(0.02)  # the subscription reaches the server
            scene.pose(_Pose())
            scene.tick(_Pose.time + 2.0)
            assert scene.written["/scene/pose"] == 1
            assert scene.written["/scene/map"] == scene.written["/scene/robot"] == 0
            frame = await asyncio.wait_for(ws.recv(), 10)
            assert json.loads(frame[13:])["pose"]["position"]["x"] == pytest.approx(0.23 * 1.0)
    finally:
        await server.close()
    # an outlet without wants() (the recorder) takes everything
    tee = _Tee()
    scene2 = SceneSink(cfg, [tee], capture_log=False)
    scene2.pose(_Pose())
    scene2.tick(_Pose.time)
    assert {t for t, _ in tee.out} >= {"/scene/map", "/health", "/scene/robot", "/scene/pose"}


def test_the_trail_is_the_json_of_its_points_each_encoded_once():
    cfg = _cfg()
    tee = _Tee()
    scene = SceneSink(cfg, [tee], capture_log=False)
    g = cfg.grid_unit_m
    for i in range(60):  # 3 s of poses at 20 Hz: a trail point every 0.2 s
        p = _Pose()
        p.time, p.x, p.y = _Pose.time + i * 0.05, 0.1 * i, -0.05 * i
        scene.pose(p)
    scene.tick(_Pose.time + 3.0)
    robot = [d for t, d in tee.out if t == "/scene/robot"]
    assert len(robot) == 1
    msg = json.loads(robot[0])
    # the bytes are exactly what json.dumps makes of the whole message
    assert robot[0] == json.dumps(msg, separators=(",", ":")).encode()
    trail = [e for e in msg["entities"] if e["id"] == "trail"][0]["lines"][0]["points"]
    assert len(trail) == len(scene.trail) >= 12  # one point per 0.2 s of pose time
    assert [(q["x"], q["y"], q["z"]) for q in trail] == [
        (round(px, 4), round(py, 4), 0.0) for _, px, py, _ in scene.trail]
    assert (trail[0]["x"], trail[-1]["x"]) == (0.0, round(scene.trail[-1][1], 4))
    assert scene.trail[-1][1] == pytest.approx(g * 0.1 * 59, abs=0.1 * g * 5)
