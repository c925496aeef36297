"""host.client against a hostile or broken server: one LinkError, never a traceback."""

from __future__ import annotations

import asyncio
import sys

import pytest

from host.client import PoseClient
from host.errors import LinkError

PY = sys.executable


async def _fake_server(lines: list[bytes]):
    async def handle(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        for line in lines:
            w.write(line)
        await w.drain()
        w.close()  # the lines arrive before the end of the stream
        try:
            await w.wait_closed()
        except OSError:
            pass

    srv = await asyncio.start_server(handle, "127.0.0.1", 0)
    return srv, srv.sockets[0].getsockname()[1]


@pytest.mark.parametrize("reply", [
    b"[" * 100_000 + b"\n",  # nested deeper than the JSON decoder recurses
    b'{"class":"VERSION"' + b"\xff" * 10 + b"\n",
    b"[1, 2]\n",
    b"not json\n",
])
async def test_a_bad_server_line_is_one_link_error(reply):
    srv, port = await _fake_server([b'{"class":"VERSION"}\n', reply])
    try:
        client = PoseClient(connect=f"127.0.0.1:{port}", timeout=5)
        await client.connect()
        with pytest.raises(LinkError, match="not a JSON"):
            await client.poll()
        await client.close()
        sync = PoseClient(connect=f"127.0.0.1:{port}", timeout=5)
        with pytest.raises(LinkError, match="not a JSON"):
            await asyncio.to_thread(lambda: [p for p in sync.watch_sync(count=1)])
    finally:
        srv.close()
        await srv.wait_closed()


async def test_host_client_says_one_line_for_a_nested_reply():
    srv, port = await _fake_server([b'{"class":"VERSION"}\n', b"[" * 100_000 + b"\n"])
    try:
        p = await asyncio.create_subprocess_exec(
            PY, "-m", "host.client", "--connect", f"127.0.0.1:{port}", "--poll",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        _out, err = await asyncio.wait_for(p.communicate(), 20)
    finally:
        srv.close()
        await srv.wait_closed()
    assert p.returncode == 1
    assert b"Traceback" not in err and len(err.strip().splitlines()) == 1
