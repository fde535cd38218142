"""An independent Foxglove WebSocket client, written from the protocol's specification
(foxglove/ws-protocol docs/spec.md, "Foxglove WebSocket protocol v1", under the subprotocol name
that spec gives it, foxglove.websocket.v1; the Foxglove app offers the same protocol as
foxglove.sdk.v1) with the `websockets` package for the WebSocket itself.

    read_ws_with_python.py URL COUNT OUT.jsonl

Connects, reads the Server Info and the Advertise messages, subscribes to every advertised channel,
prints "subscribed" (the test starts publishing then), and receives until COUNT messages arrived on
/navfuse/pose/wire. Writes one JSON line per message: topic, channel's schema name and encoding,
the Message Data's timestamp (ns), the wall-clock time of its arrival here (ns) and the decoded JSON
payload; the first line holds the Server Info and the channels advertised.
"""

import json
import struct
import sys
import time

from websockets.sync.client import connect

url, count, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
WANT = {
    "/navfuse/location",
    "/navfuse/pose",
    "/tf",
    "/navfuse/pose/wire",
    "/navfuse/health",
    "/navfuse/heading",
}

with connect(url, subprotocols=["foxglove.websocket.v1"], max_size=None, open_timeout=10) as ws:
    assert ws.subprotocol == "foxglove.websocket.v1", ws.subprotocol
    info, channels = None, {}
    deadline = time.time() + 20
    while info is None or not WANT <= {c["topic"] for c in channels.values()}:
        assert time.time() < deadline, f"advertised: {sorted(c['topic'] for c in channels.values())}"
        m = ws.recv(timeout=20)
        assert isinstance(m, str), "before subscribing the server sends only JSON"
        m = json.loads(m)
        if m["op"] == "serverInfo":
            info = m
        elif m["op"] == "advertise":
            for c in m["channels"]:
                channels[c["id"]] = c
    # One subscription per channel; the subscription id is ours to choose.
    subs = {}
    for k, cid in enumerate(sorted(channels)):
        subs[100 + k] = channels[cid]
    ws.send(json.dumps({
        "op": "subscribe",
        "subscriptions": [{"id": s, "channelId": c["id"]} for s, c in subs.items()],
    }))
    print("subscribed", flush=True)
    with open(out, "w") as f:
        f.write(json.dumps({"serverInfo": info, "channels": list(channels.values())}) + "\n")
        wire = 0
        while wire < count:
            m = ws.recv(timeout=30)
            t_rx = time.time_ns()
            if isinstance(m, str):
                continue  # status or further advertisements
            op = m[0]
            if op != 1:
                continue  # only Message Data (opcode 1) is asked for
            sub, ts = struct.unpack_from("<IQ", m, 1)
            c = subs[sub]
            payload = m[13:]
            assert c["encoding"] == "json", c
            f.write(json.dumps({
                "topic": c["topic"],
                "schemaName": c["schemaName"],
                "schemaEncoding": c["schemaEncoding"],
                "timestamp": ts,
                "recv_ns": t_rx,
                "data": json.loads(payload),
            }) + "\n")
            if c["topic"] == "/navfuse/pose/wire":
                wire += 1
