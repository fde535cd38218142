#!/usr/bin/env python3
"""Subscribe to a navfuse node over Zenoh and decode its messages (pose, heading, health).

The messages are postcard encodings of the types of navfuse-proto (byte layout: proto/README.md);
this file decodes them with the standard library only, so a Python logger needs nothing from the
navfuse crates. The Zenoh session needs eclipse-zenoh (pip install eclipse-zenoh==1.10.2).

    # live, against `navfuse run --config config/node-replay.toml` (peer listening on 127.0.0.1:7447):
    python3 examples/python/navfuse_subscriber.py --connect tcp/127.0.0.1:7447
    python3 examples/python/navfuse_subscriber.py --connect tcp/127.0.0.1:7447 --key 'navfuse/*/heading' --json

    # offline, the frames of `navfuse replay --recording … --poses FILE` (u32 LE length + message):
    python3 examples/python/navfuse_subscriber.py --file poses.bin --type pose --json
"""

import argparse
import json
import math
import struct
import sys

# Major and minor version of the layouts this decoder knows (proto/README.md, "Versions"): another
# major is refused; a newer minor has fields appended at the end, which are ignored; an older minor
# lacks the newest fields, which read as zero.
SCHEMA_VERSION = 2
SCHEMA_MINOR = 2
MINOR_PADDING = 128
MODES = ["align", "nav", "coast", "degraded"]


class DecodeError(Exception):
    pass


class Reader:
    """postcard's primitives: unsigned integers as LEB128 varints, floats as little-endian IEEE 754,
    fixed-size arrays as their elements, strings and sequences as a varint length + items, Option as
    a 0/1 byte + value, enums as a varint variant index."""

    def __init__(self, data: bytes):
        self.b = data
        self.i = 0
        self.sent_len = len(data)
        self.minor = SCHEMA_MINOR

    def varint(self, max_bits: int) -> int:
        v, shift = 0, 0
        while True:
            if self.i >= len(self.b):
                raise DecodeError("truncated varint")
            byte = self.b[self.i]
            self.i += 1
            v |= (byte & 0x7F) << shift
            if not byte & 0x80:
                break
            shift += 7
            if shift >= max_bits + 7:
                raise DecodeError("varint too long")
        if v >> max_bits:
            raise DecodeError("varint out of range")
        return v

    def u16(self) -> int:
        return self.varint(16)

    def u32(self) -> int:
        return self.varint(32)

    def u64(self) -> int:
        return self.varint(64)

    def _fixed(self, fmt: str, n: int):
        if self.i + n > len(self.b):
            raise DecodeError("truncated")
        v = struct.unpack_from(fmt, self.b, self.i)
        self.i += n
        return v

    def f32(self) -> float:
        return self._fixed("<f", 4)[0]

    def f64(self) -> float:
        return self._fixed("<d", 8)[0]

    def f32s(self, n: int) -> list:
        return list(self._fixed("<%df" % n, 4 * n))

    def bool(self) -> bool:
        v = self._fixed("<B", 1)[0]
        if v > 1:
            raise DecodeError("bad bool")
        return v == 1

    def string(self) -> str:
        n = self.u64()
        if self.i + n > len(self.b):
            raise DecodeError("truncated string")
        s = self.b[self.i : self.i + n].decode("utf-8")
        self.i += n
        return s

    def mode(self) -> str:
        k = self.u32()
        if k >= len(MODES):
            raise DecodeError("bad mode %d" % k)
        return MODES[k]

    def versions(self) -> dict:
        """The message's major and minor version (first two fields)."""
        v = self.u16()
        if v != SCHEMA_VERSION:
            raise DecodeError("schema version %d, this decoder reads %d" % (v, SCHEMA_VERSION))
        self.minor = self.u16()
        if self.minor < SCHEMA_MINOR:
            # An older sender: the fields appended since read as zero.
            self.b = self.b + bytes(MINOR_PADDING)
        return {"schema": v, "minor": self.minor}


def _done(r: Reader, msg: dict) -> dict:
    if r.minor > SCHEMA_MINOR:
        return msg  # a newer sender: the fields appended after ours are ignored
    if r.minor < SCHEMA_MINOR:
        if r.i < r.sent_len:
            raise DecodeError("%d trailing bytes" % (r.sent_len - r.i))
        return msg
    if r.i != len(r.b):
        raise DecodeError("%d trailing bytes" % (len(r.b) - r.i))
    return msg


def _times(r: Reader) -> dict:
    return {
        "seq": r.u64(),
        "gps_week": r.u16(),
        "t_gps_s": r.f64(),
        "t_tai_ns": r.u64(),
        "t_host_ns": r.u64(),
        "t_host_unix_ns": r.u64(),
    }


def _pose_fields(r: Reader, m: dict) -> dict:
    m.update(_times(r))
    m.update({
        "lat_deg": r.f64(),
        "lon_deg": r.f64(),
        "alt_m": r.f64(),
        "vel_ned_mps": r.f32s(3),
        "q_nb": r.f32s(4),
        "euler_rad": r.f32s(3),
        "omega_b_radps": r.f32s(3),
        "std_pos_ned_m": r.f32s(3),
        "std_vel_ned_mps": r.f32s(3),
        "std_euler_rad": r.f32s(3),
        "mode": r.mode(),
    })
    return m


def decode_pose(data: bytes) -> dict:
    r = Reader(data)
    return _done(r, _pose_fields(r, r.versions()))


def decode_heading(data: bytes) -> dict:
    r = Reader(data)
    m = r.versions()
    m.update(_times(r))
    m.update({"yaw_rad": r.f32(), "std_yaw_rad": r.f32(), "mode": r.mode()})
    return _done(r, m)


def _port(r: Reader) -> dict:
    return {
        "name": r.string(),
        "kind": r.string(),
        "connected": r.bool(),
        "lost_count": r.u32(),
        "rate_hz": r.f32(),
        "last_seen_age_s": r.f32(),
        "bytes": r.u64(),
        "frames": r.u64(),
        "parse_errors": r.u64(),
        "skipped_bytes": r.u64(),
        "rejected": r.u64(),
    }


def decode_health(data: bytes) -> dict:
    r = Reader(data)
    m = r.versions()
    m.update({"seq": r.u64(), "t_host_ns": r.u64(), "t_host_unix_ns": r.u64(), "uptime_s": r.f64(),
              "mode": r.mode()})
    m["ports"] = [_port(r) for _ in range(r.u64())]
    m["gnss_quality"] = r.string()
    m["gnss_std_h_m"] = r.f32()
    m["gnss_num_sv"] = r.u32()
    m["pos_test_ratio"] = r.f32()
    m["vel_test_ratio"] = r.f32()
    m["updates_accepted"] = r.u64()
    m["updates_rejected"] = r.u64()
    m["imu_dropped"] = r.u64()
    m["gnss_late"] = r.u64()
    m["latency_p50_us"] = r.f32()
    m["latency_p99_us"] = r.f32()
    m["latency_max_us"] = r.f32()
    # appended in 2.1
    m["fading"] = r.f32()
    m["gnss_pos_noise_scale"] = r.f32()
    m["gnss_vel_noise_scale"] = r.f32()
    for k in ("outliers", "divergences", "resets", "reinits", "imu_gaps"):
        m[k] = r.u64()
    # appended in 2.2
    m["gyro_noise_scale"] = r.f32()
    return _done(r, m)


def decode_status(data: bytes) -> dict:
    r = Reader(data)
    m = r.versions()
    m.update({
        "node": r.string(),
        "version": r.string(),
        "config": r.string(),
        "uptime_s": r.f64(),
        "mode": r.mode(),
    })
    # The Pose inside carries its own versions (the same as the Status's).
    m["last_pose"] = _pose_fields(r, {"schema": r.u16(), "minor": r.u16()}) if r.bool() else None
    return _done(r, m)


DECODERS = {"pose": decode_pose, "heading": decode_heading, "health": decode_health, "status": decode_status}


def decode(kind: str, data: bytes) -> dict:
    return DECODERS[kind](data)


def kind_of_key(key: str) -> str:
    # navfuse/<node>/<kind>
    return key.rsplit("/", 1)[-1]


def human(kind: str, m: dict) -> str:
    d = math.degrees
    if kind == "pose":
        r, p, y = (d(a) for a in m["euler_rad"])
        return "pose #%-7d t_gps %12.3f  %.7f° %.7f° %8.2f m  rpy (%6.2f %6.2f %7.2f)° σyaw %5.2f°  %s" % (
            m["seq"], m["t_gps_s"], m["lat_deg"], m["lon_deg"], m["alt_m"], r, p, y,
            d(m["std_euler_rad"][2]), m["mode"])
    if kind == "heading":
        return "heading #%-7d %9.3f° ± %.3f°  %s" % (m["seq"], d(m["yaw_rad"]), d(m["std_yaw_rad"]), m["mode"])
    if kind == "health":
        ports = " | ".join(
            "%s %s %.0f Hz errors %d lost %d" % (
                p["name"], "up" if p["connected"] else "DOWN", p["rate_hz"], p["parse_errors"], p["lost_count"])
            for p in m["ports"])
        return "health #%d %s | %s | GNSS %s σh %.2f m | fading %.2f R×(%.2f, %.2f) Q_gyro×%.2f divergences %d resets %d" % (
            m["seq"], m["mode"], ports, m["gnss_quality"], m["gnss_std_h_m"], m["fading"],
            m["gnss_pos_noise_scale"], m["gnss_vel_noise_scale"], m["gyro_noise_scale"], m["divergences"],
            m["resets"])
    return json.dumps(m)


def emit(kind: str, m: dict, as_json: bool, key: str = ""):
    if as_json:
        print(json.dumps({"key": key, "kind": kind, "msg": m}), flush=True)
    else:
        print(human(kind, m), flush=True)


def read_frames(path: str):
    """The frames of `navfuse replay --poses`: u32 little-endian length, then the message."""
    with open(path, "rb") as f:
        data = f.read()
    i = 0
    while i < len(data):
        if i + 4 > len(data):
            raise DecodeError("%s: truncated length at byte %d" % (path, i))
        (n,) = struct.unpack_from("<I", data, i)
        i += 4
        if i + n > len(data):
            raise DecodeError("%s: truncated frame at byte %d" % (path, i))
        yield data[i : i + n]
        i += n


def live(args) -> int:
    try:
        import zenoh
    except ImportError:
        print("error: the live subscriber needs eclipse-zenoh: pip install eclipse-zenoh==1.10.2", file=sys.stderr)
        return 2
    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    if not args.zenoh_config:
        conf.insert_json5("mode", json.dumps(args.mode))
        if args.connect:
            conf.insert_json5("connect/endpoints", json.dumps(args.connect))
        if args.no_scouting or args.connect:
            conf.insert_json5("scouting/multicast/enabled", "false")
    key = args.key or ("navfuse/%s/**" % (args.node or "*"))
    n = 0
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key)
        print("listening on %s" % key, file=sys.stderr, flush=True)
        for sample in sub:
            k = str(sample.key_expr)
            kind = kind_of_key(k)
            if kind not in DECODERS:
                continue
            try:
                m = decode(kind, sample.payload.to_bytes())
            except (DecodeError, UnicodeDecodeError) as e:
                print("%s: %s" % (k, e), file=sys.stderr, flush=True)
                continue
            emit(kind, m, args.json, k)
            n += 1
            if args.count and n >= args.count:
                break
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--mode", default="peer", choices=["peer", "client"])
    ap.add_argument("--zenoh-config", help="a Zenoh json5 configuration file (replaces --mode/--connect)")
    ap.add_argument("--no-scouting", action="store_true")
    ap.add_argument("--node", help="node name (default: every node)")
    ap.add_argument("--key", help="key expression (default navfuse/<node>/**)")
    ap.add_argument("--count", type=int, default=0, help="stop after this many messages")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--file", help="decode length-prefixed frames from this file instead of subscribing")
    ap.add_argument("--type", default="pose", choices=sorted(DECODERS), help="message type of --file")
    args = ap.parse_args()
    if args.file:
        try:
            for frame in read_frames(args.file):
                emit(args.type, decode(args.type, frame), args.json)
        except (OSError, DecodeError, UnicodeDecodeError) as e:
            print("error: %s" % e, file=sys.stderr)
            return 1
        return 0
    try:
        return live(args)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
