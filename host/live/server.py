"""The live Foxglove view: a WebSocket server (foxglove-sdk, the ``live`` extra) for the scene.

    server = LiveServer("127.0.0.1", 8765)      # host-daemon --live [HOST:]PORT
    scene = SceneSink(cfg, [server, ...])        # the scene writes, the server serves
    await server.start(); ...; await server.close()

Foxglove connects to ``ws://HOST:PORT`` (subprotocol ``foxglove.sdk.v1``) and the layout in
``foxglove/layout.json`` shows the scene. The SDK runs its own threads; ``log()`` never blocks
on a slow client (it drops that client's oldest messages). The server does not replay what
was logged before a client subscribed, so a subscription asks the scene (on the event loop)
to redraw the map at once instead of at its next 1 Hz redraw.

Listening beyond loopback shows the site to the network: it is logged as a warning.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import Any

from foxglove.websocket import ServerListener

import foxglove
from host.daemon.sinks import Sink

log = logging.getLogger(__name__)

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


class _Listener(ServerListener):
    def __init__(self, owner: LiveServer) -> None:
        self.owner = owner

    def on_subscribe(self, client: Any, channel: Any) -> None:  # a tokio thread
        self.owner.subscribed(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass


class LiveServer(Sink):
    """A Foxglove WebSocket server with one JSON channel per scene topic: an Outlet of the
    scene, and a Sink only for its lifecycle (the scene is the one that draws)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, name: str = "optiloc",
                 schemas: dict[str, tuple[str, dict[str, Any]]] | None = None,
                 on_subscribe: Callable[[str], None] | None = None) -> None:
        self.host = host
        self.schemas = dict(schemas or {})
        self.port = port
        self.name = name
        self.on_subscribe = on_subscribe
        self.context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._server: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.subscriptions = 0

    async def start(self) -> None:
        """Bind and serve; OSError (one line) if the address cannot be used."""
        self._loop = asyncio.get_running_loop()
        for topic, (name, schema) in self.schemas.items():  # advertised from the start
            self._channel(topic, name, schema)
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host, port=self.port,
                                                 context=self.context,
                                                 server_listener=_Listener(self))
        except RuntimeError as err:  # "Failed to bind port"
            raise OSError(f"--live {self.host}:{self.port}: {err}") from err
        self.port = int(self._server.port)
        if self.host not in LOOPBACK_HOSTS:
            log.warning("live view on %s:%d: the site is now shown to the network",
                        self.host, self.port)
        log.info("live view: ws://%s:%d (Foxglove: Open connection, then Layouts > Import "
                 "foxglove/layout.json)", self.host, self.port)

    async def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()

    # ------------------------------------------------------------------ outlet
    def write_json(self, topic: str, schema_name: str, schema: dict[str, Any], t: float,
                   data: bytes) -> None:
        ch = self._channels.get(topic) or self._channel(topic, schema_name, schema)
        ch.log(data, log_time=max(0, int(round(t * 1e9))))

    def wants(self, topic: str) -> bool:
        """Whether a client is subscribed to ``topic`` (else the scene need not encode it)."""
        ch = self._channels.get(topic)
        return ch is None or ch.has_sinks()  # an unknown topic: its channel is made on write

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> foxglove.Channel:
        ch = foxglove.Channel(topic, schema=foxglove.Schema(
            name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()),
            message_encoding="json", context=self.context)
        self._channels[topic] = ch
        return ch

    def subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic`` (any thread): tell the event loop."""
        self.subscriptions += 1
        loop, cb = self._loop, self.on_subscribe
        if loop is not None and cb is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(cb, topic)
            except RuntimeError:
                pass
