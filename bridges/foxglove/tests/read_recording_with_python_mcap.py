"""Reads navfuse-export's MCAP of a raw recording with the Python `mcap` package (an independent
reader): writes each raw channel's bytes, decoded from base64 and joined in file order, to
OUTDIR/<port>.bin and prints a JSON summary (counts, schemas, the offset log_time − t_host_ns, the
port events and the header metadata).
usage: read_recording_with_python_mcap.py FILE.mcap OUTDIR"""
import base64, json, os, sys

from mcap.reader import make_reader

path, outdir = sys.argv[1], sys.argv[2]
out = {"counts": {}, "schemas": {}, "offsets": [], "events": [], "metadata": {}, "channel_metadata": {},
       "port_mismatch": 0}
streams = {}
with open(path, "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        out["counts"][channel.topic] = out["counts"].get(channel.topic, 0) + 1
        s = json.loads(schema.data)
        out["schemas"][channel.topic] = [schema.name, schema.encoding, channel.message_encoding,
                                         s["properties"].get("data", {}).get("contentEncoding")]
        out["channel_metadata"][channel.topic] = dict(channel.metadata)
        m = json.loads(message.data)
        off = message.log_time - m["t_host_ns"]
        if off not in out["offsets"]:
            out["offsets"].append(off)
        if channel.topic == "/navfuse/raw/events":
            out["events"].append([m["port"], m["event"], m["t_host_ns"]])
            continue
        out["port_mismatch"] += channel.topic != "/navfuse/raw/" + m["port"]
        streams.setdefault(m["port"], bytearray()).extend(base64.b64decode(m["data"]))
    f.seek(0)
    for md in make_reader(f).iter_metadata():
        out["metadata"][md.name] = dict(md.metadata)
for port, b in streams.items():
    with open(os.path.join(outdir, port + ".bin"), "wb") as g:
        g.write(b)
print(json.dumps(out))
