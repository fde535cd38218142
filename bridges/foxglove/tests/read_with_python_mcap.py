"""Reads navfuse-export's MCAP with the Python `mcap` package (an independent reader) and compares
every message with the solution row it came from (and, when given, the raw IMU and GNSS rows).
usage: read_with_python_mcap.py FILE.mcap SOLUTION.csv [IMU.csv GNSS.csv] -> JSON summary on stdout."""
import csv, json, math, sys

from mcap.reader import make_reader

path, sol = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(sol)))
by_ns = {round(float(r["t_s"]) * 1e9): r for r in rows}
raw = {}
if len(sys.argv) > 4:
    for topic, f in (("/navfuse/imu", sys.argv[3]), ("/navfuse/gnss", sys.argv[4])):
        raw[topic] = {round(float(r["t_s"]) * 1e9): r for r in csv.DictReader(open(f))}
    raw["/navfuse/gnss/fix"] = raw["/navfuse/gnss"]


def zyx(x, y, z, w):
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [math.degrees(a) for a in (roll, pitch, yaw)]


def wrap(d):
    return (d + 180.0) % 360.0 - 180.0


out = {"counts": {}, "schemas": {}, "errors": {"lat_deg": 0.0, "lon_deg": 0.0, "alt_m": 0.0,
       "enu_euler_deg": 0.0, "cov": 0.0, "tf_vs_pose": 0.0, "solution_fields": 0, "unmatched": 0,
       "stamp_ns": 0, "raw_fields": 0, "raw_unmatched": 0, "gnss_fix": 0.0}}
e = out["errors"]
with open(path, "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        out["counts"][channel.topic] = out["counts"].get(channel.topic, 0) + 1
        out["schemas"][channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
        m = json.loads(message.data)
        if channel.topic in raw:
            r = raw[channel.topic].get(message.log_time)
            if r is None:
                e["raw_unmatched"] += 1
                continue
            if channel.topic == "/navfuse/gnss/fix":
                e["gnss_fix"] = max(e["gnss_fix"], abs(m["latitude"] - float(r["lat_deg"])),
                                    abs(m["longitude"] - float(r["lon_deg"])),
                                    abs(m["position_covariance"][4] - float(r["std_n_m"]) ** 2))
            else:
                for k, v in r.items():
                    if v == "":
                        e["raw_fields"] += m[k] is not None
                    else:
                        e["raw_fields"] += abs(m[k] - float(v)) > 1e-12 * max(1.0, abs(float(v)))
            continue
        r = by_ns.get(message.log_time)
        if r is None:
            e["unmatched"] += 1
            continue
        if "timestamp" in m:
            ns = m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"]
            e["stamp_ns"] = max(e["stamp_ns"], abs(ns - message.log_time))
        if channel.topic == "/navfuse/location":
            e["lat_deg"] = max(e["lat_deg"], abs(m["latitude"] - float(r["lat_deg"])))
            e["lon_deg"] = max(e["lon_deg"], abs(m["longitude"] - float(r["lon_deg"])))
            e["alt_m"] = max(e["alt_m"], abs(m["altitude"] - float(r["alt_m"])))
            c = m["position_covariance"]
            want = [float(r["std_e_m"]) ** 2, float(r["std_n_m"]) ** 2, float(r["std_d_m"]) ** 2]
            e["cov"] = max(e["cov"], max(abs(c[0] - want[0]), abs(c[4] - want[1]), abs(c[8] - want[2])))
        elif channel.topic == "/navfuse/pose":
            o = m["pose"]["orientation"]
            got = zyx(o["x"], o["y"], o["z"], o["w"])
            # REP-103 base_link (FLU) in ENU: roll as FRD's, pitch negated, yaw = 90° − NED yaw.
            want = [float(r["roll_deg"]), -float(r["pitch_deg"]), 90.0 - float(r["yaw_deg"])]
            e["enu_euler_deg"] = max(e["enu_euler_deg"], max(abs(wrap(a - b)) for a, b in zip(got, want)))
            out.setdefault("_pose", {})[message.log_time] = m["pose"]
        elif channel.topic == "/tf":
            p = out.get("_pose", {}).get(message.log_time)
            if p is not None:
                d = [abs(p["position"][k] - m["translation"][k]) for k in "xyz"]
                d += [abs(p["orientation"][k] - m["rotation"][k]) for k in "xyzw"]
                e["tf_vs_pose"] = max(e["tf_vs_pose"], max(d))
        elif channel.topic == "/navfuse/solution":
            for k, v in r.items():
                if k == "mode":
                    e["solution_fields"] += m[k] != v
                else:
                    e["solution_fields"] += abs(m[k] - float(v)) > 1e-12 * max(1.0, abs(float(v)))
out.pop("_pose", None)
out["rows"] = len(rows)
print(json.dumps(out))
