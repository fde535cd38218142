"""Decodes navfuse-mavlink's output with pymavlink (an independent implementation) over UDP and over
a pseudo-terminal, and compares every frame with the solution row it came from.

usage: decode_with_pymavlink.py BRIDGE SOLUTION.csv [bridge args...]  -> JSON summary on stdout
"""
import csv, json, math, os, select, socket, subprocess, sys, time, tty

from pymavlink.dialects.v20 import common as mav

bridge, sol = sys.argv[1], sys.argv[2]
extra = sys.argv[3:]
rows = list(csv.DictReader(open(sol)))
t0 = float(rows[0]["t_s"])
by_ms = {round((float(r["t_s"]) - t0) * 1000): r for r in rows}
by_us = {round((float(r["t_s"]) - t0) * 1e6): r for r in rows}


def euler(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [math.degrees(a) for a in (roll, pitch, yaw)]


def wrap(d):
    return (d + 180.0) % 360.0 - 180.0


def check(msgs, bad):
    s = {"bad_crc": bad, "counts": {}, "rates_hz": {}, "seq_gaps": 0, "errors": {}}
    times = {}
    err = {"att_deg": 0.0, "gimbal_att_deg": 0.0, "lat_e7": 0, "lon_e7": 0, "alt_mm": 0, "v_cms": 0,
           "hdg_cdeg": 0, "gimbal_v_mps": 0.0, "h_acc_mm": 0, "flag_mismatch": 0, "unmatched": 0}
    last_seq = None
    for m in msgs:
        t = m.get_type()
        s["counts"][t] = s["counts"].get(t, 0) + 1
        seq = m.get_seq()
        if last_seq is not None and seq != (last_seq + 1) % 256:
            s["seq_gaps"] += 1
        last_seq = seq
        if t == "ATTITUDE_QUATERNION":
            r = by_ms.get(m.time_boot_ms)
            times.setdefault(t, []).append(m.time_boot_ms / 1e3)
            if r is None:
                err["unmatched"] += 1
                continue
            e = euler([m.q1, m.q2, m.q3, m.q4])
            ref = [float(r["roll_deg"]), float(r["pitch_deg"]), float(r["yaw_deg"])]
            err["att_deg"] = max(err["att_deg"], max(abs(wrap(a - b)) for a, b in zip(e, ref)))
        elif t == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE":
            r = by_us.get(m.time_boot_us)
            times.setdefault(t, []).append(m.time_boot_us / 1e6)
            if r is None:
                err["unmatched"] += 1
                continue
            e = euler(list(m.q))
            ref = [float(r["roll_deg"]), float(r["pitch_deg"]), float(r["yaw_deg"])]
            err["gimbal_att_deg"] = max(err["gimbal_att_deg"], max(abs(wrap(a - b)) for a, b in zip(e, ref)))
            for a, k in zip((m.vx, m.vy, m.vz), ("vn_mps", "ve_mps", "vd_mps")):
                err["gimbal_v_mps"] = max(err["gimbal_v_mps"], abs(a - float(r[k])))
            attitude_ok = r["mode"] != "align" and float(r["std_yaw_deg"]) <= 2.0
            if bool(m.estimator_status & mav.ESTIMATOR_ATTITUDE) != attitude_ok:
                err["flag_mismatch"] += 1
        elif t == "GLOBAL_POSITION_INT":
            r = by_ms.get(m.time_boot_ms)
            times.setdefault(t, []).append(m.time_boot_ms / 1e3)
            if r is None:
                err["unmatched"] += 1
                continue
            err["lat_e7"] = max(err["lat_e7"], abs(m.lat - float(r["lat_deg"]) * 1e7))
            err["lon_e7"] = max(err["lon_e7"], abs(m.lon - float(r["lon_deg"]) * 1e7))
            err["alt_mm"] = max(err["alt_mm"], abs(m.alt - float(r["alt_m"]) * 1e3))
            for a, k in zip((m.vx, m.vy, m.vz), ("vn_mps", "ve_mps", "vd_mps")):
                err["v_cms"] = max(err["v_cms"], abs(a - float(r[k]) * 100))
            err["hdg_cdeg"] = max(err["hdg_cdeg"], abs(wrap(m.hdg / 100.0 - float(r["yaw_deg"]))) * 100)
        elif t == "GPS_RAW_INT":
            r = by_us.get(m.time_usec)
            times.setdefault(t, []).append(m.time_usec / 1e6)
            if r is None:
                err["unmatched"] += 1
                continue
            h = math.hypot(float(r["std_n_m"]), float(r["std_e_m"])) * 1e3
            err["h_acc_mm"] = max(err["h_acc_mm"], abs(m.h_acc - h))
        elif t == "HEARTBEAT":
            times.setdefault(t, []).append(None)
    span = (float(rows[-1]["t_s"]) - t0)
    for t, v in times.items():
        s["rates_hz"][t] = len(v) / span if span > 0 else 0.0
    s["errors"] = err
    return s


def parse(chunks):
    p = mav.MAVLink(None)
    p.robust_parsing = True
    out, bad = [], 0
    for c in chunks:
        for m in p.parse_buffer(c) or []:
            if m.get_type() == "BAD_DATA":
                bad += 1
            else:
                out.append(m)
    return out, bad


def over_udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    p = subprocess.Popen([bridge, "--from-solution", sol, "--udp", f"127.0.0.1:{port}"] + extra)
    chunks = []
    while True:
        r, _, _ = select.select([s], [], [], 0.5)
        if r:
            chunks.append(s.recv(65536))
        elif p.poll() is not None:
            break
    if p.wait() != 0:
        raise SystemExit("bridge failed over UDP")
    return check(*parse(chunks))


def over_pty():
    master, slave = os.openpty()
    tty.setraw(slave)  # no line discipline: the bytes as written
    name = os.ttyname(slave)
    p = subprocess.Popen([bridge, "--from-solution", sol, "--serial", name] + extra)
    chunks = []
    while True:
        r, _, _ = select.select([master], [], [], 0.5)
        if r:
            chunks.append(os.read(master, 65536))
        elif p.poll() is not None:
            break
    if p.wait() != 0:
        raise SystemExit("bridge failed over the pty")
    os.close(slave)
    return check(*parse(chunks))


print(json.dumps({"udp": over_udp(), "pty": over_pty()}))
