"""Foxglove: a WebSocket client speaking the Foxglove protocol sees the channels and beliefs."""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import pytest

from phasefilter.live import ArraySource, FoxgloveSink, Service
from tests.live.conftest import stream_at_rest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")


def test_a_foxglove_client_sees_channels_with_schemas_and_receives_beliefs(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=31)
    sink = FoxgloveSink(port=0)
    source = ArraySource(t, y, realtime=True)
    service = Service(live_library, source, [sink])
    received: dict = {"advertise": None, "beliefs": []}
    ready = threading.Event()

    async def client(port: int) -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]
        ) as ws:
            info = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
            assert info["op"] == "serverInfo"
            advertise = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
            received["advertise"] = advertise
            ids = {c["topic"]: c["id"] for c in advertise["channels"]}
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": ids["/phasefilter/belief"]}],
                    }
                )
            )
            ready.set()
            while len(received["beliefs"]) < 20:
                message = await asyncio.wait_for(ws.recv(), 5.0)
                if isinstance(message, bytes) and message[0] == 1:  # messageData
                    (subscription,) = struct.unpack_from("<I", message, 1)
                    assert subscription == 7
                    received["beliefs"].append(json.loads(message[1 + 4 + 8 :]))

    def run_client() -> None:
        while sink.port is None:  # the server starts when the service opens its sinks
            threading.Event().wait(0.01)
        asyncio.run(client(sink.port))

    thread = threading.Thread(target=run_client, daemon=True)
    thread.start()
    original_read = source.read

    def read_after_subscribe(timeout):  # hold the replay until the client listens
        ready.wait(10.0)
        return original_read(timeout)

    source.read = read_after_subscribe
    stats = service.run(duration=20.0, max_samples=60)
    thread.join(10.0)
    assert stats.n_samples == 60
    topics = {c["topic"]: c for c in received["advertise"]["channels"]}
    assert set(topics) == {"/phasefilter/belief", "/phasefilter/robot"}
    schema = json.loads(topics["/phasefilter/belief"]["schema"])
    assert topics["/phasefilter/belief"]["schemaEncoding"] == "jsonschema"
    assert set(schema["properties"]["tasks"]["properties"]) == set(live_library.names)
    beliefs = received["beliefs"]
    assert len(beliefs) >= 20
    assert all(b["status"] in ("rest", "filtered") for b in beliefs)
    assert all(set(b["tasks"]) == set(live_library.names) for b in beliefs)
