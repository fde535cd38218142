"""Subscribes as a ROS 2 node on rmw_zenoh would see navfuse-ros2, and decodes what it gets with an
independent implementation (the rosbags package's CDR deserializer and RIHS01 type hashes).

usage: decode_with_rosbags.py BRIDGE_EXE SOLUTION_CSV DOMAIN NAMESPACE DISTRO [BRIDGE ARGS...]

Listens on a free TCP port on 127.0.0.1 (a Zenoh peer in the role of the ROS machine's router),
records every liveliness token under @ros2_lv/<domain> and every sample under <domain>/**, runs the
bridge on the solution file connected to it, then compares each message with the solution row it
came from, computed here from FORMATS.md's definitions (NED/FRD, ZYX Euler angles) and REP-103's
(ENU/FLU). Prints a JSON summary on stdout.
"""
import csv
import json
import math
import socket
import subprocess
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

exe, solution, domain, namespace, distro = sys.argv[1:6]
extra = sys.argv[6:]
domain = int(domain)
store = get_typestore(Stores.ROS2_JAZZY)

TOPICS = {
    "navfuse/fix": ("sensor_msgs/msg/NavSatFix", "sensor_msgs::msg::dds_::NavSatFix_"),
    "navfuse/odom": ("nav_msgs/msg/Odometry", "nav_msgs::msg::dds_::Odometry_"),
    "navfuse/imu": ("sensor_msgs/msg/Imu", "sensor_msgs::msg::dds_::Imu_"),
    "/tf": ("tf2_msgs/msg/TFMessage", "tf2_msgs::msg::dds_::TFMessage_"),
}


def fq(topic):
    return topic if topic.startswith("/") else namespace + "/" + topic


def type_hash(ros_type):
    return store.hash_rihs01(ros_type) if distro == "jazzy" else "TypeHashNotSupported"


with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
conf = zenoh.Config.from_json5(
    '{"mode":"peer","listen":{"endpoints":["tcp/127.0.0.1:%d"]},'
    '"scouting":{"multicast":{"enabled":false}}}' % port
)
session = zenoh.open(conf)
lock = threading.Lock()
tokens, samples = [], []


def on_token(sample):
    with lock:
        tokens.append((str(sample.kind), str(sample.key_expr)))


def on_sample(sample):
    att = sample.attachment.to_bytes() if sample.attachment is not None else b""
    with lock:
        samples.append((str(sample.key_expr), sample.payload.to_bytes(), att, time.time_ns()))


lsub = session.liveliness().declare_subscriber("@ros2_lv/%d/**" % domain, on_token, history=True)
dsub = session.declare_subscriber("%d/**" % domain, on_sample)
t_start = time.time_ns()
run = subprocess.run(
    [exe, "--from-solution", solution, "--connect", "tcp/127.0.0.1:%d" % port,
     "--domain", str(domain), "--namespace", namespace, "--distro", distro, "--wait-subscriber-s", "10"]
    + extra,
    capture_output=True, text=True, timeout=120,
)
time.sleep(0.5)
t_end = time.time_ns()
lsub.undeclare()
dsub.undeclare()
session.close()
if run.returncode != 0:
    sys.exit("bridge failed: " + run.stderr)

# --- the solution, as FORMATS.md defines it -------------------------------------------------------
rows = []
with open(solution) as f:
    for r in csv.DictReader(f):
        rows.append({k: (v if k == "mode" else float(v)) for k, v in r.items()})


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def r_nb(roll, pitch, yaw):
    """Body FRD -> NED of ZYX Euler angles [rad]: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = [[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]
    ry = [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
    rx = [[1, 0, 0], [0, cr, -sr], [0, sr, cr]]
    return matmul(rz, matmul(ry, rx))


ENU_NED = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
FRD_FLU = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]


def r_enu_flu(row):
    rpy = [math.radians(row[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")]
    return matmul(ENU_NED, matmul(r_nb(*rpy), FRD_FLU))


def r_of_quat(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def ros_rpy(q):
    """tf2's getRPY of a quaternion (x, y, z, w)."""
    x, y, z, w = q.x, q.y, q.z, q.w
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [math.degrees(a) for a in (roll, pitch, yaw)]


def wrap180(a):
    return (a + 180.0) % 360.0 - 180.0


def ecef(lat, lon, h):
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    la, lo = math.radians(lat), math.radians(lon)
    n = a / math.sqrt(1 - e2 * math.sin(la) ** 2)
    return [(n + h) * math.cos(la) * math.cos(lo), (n + h) * math.cos(la) * math.sin(lo),
            (n * (1 - e2) + h) * math.sin(la)]


o = rows[0]
o_ecef = ecef(o["lat_deg"], o["lon_deg"], o["alt_m"])
la0, lo0 = math.radians(o["lat_deg"]), math.radians(o["lon_deg"])
ECEF_ENU = [[-math.sin(lo0), math.cos(lo0), 0],
            [-math.sin(la0) * math.cos(lo0), -math.sin(la0) * math.sin(lo0), math.cos(la0)],
            [math.cos(la0) * math.cos(lo0), math.cos(la0) * math.sin(lo0), math.sin(la0)]]


def enu(row):
    p = ecef(row["lat_deg"], row["lon_deg"], row["alt_m"])
    d = [p[i] - o_ecef[i] for i in range(3)]
    return [sum(ECEF_ENU[i][k] * d[k] for k in range(3)) for i in range(3)]


def rate_flu(prev, row):
    """Body rate between two rows' attitudes [rad/s, FLU]: the log of R0^T R1 over dt."""
    if prev is None:
        return [0.0, 0.0, 0.0]
    rpy0 = [math.radians(prev[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")]
    rpy1 = [math.radians(row[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")]
    d = matmul(transpose(r_nb(*rpy0)), r_nb(*rpy1))
    c = max(-1.0, min(1.0, (d[0][0] + d[1][1] + d[2][2] - 1) / 2))
    ang = math.acos(c)
    v = [d[2][1] - d[1][2], d[0][2] - d[2][0], d[1][0] - d[0][1]]
    k = ang / (2 * math.sin(ang)) if ang > 1e-12 else 0.5
    dt = row["t_s"] - prev["t_s"]
    w = [x * k / dt for x in v]
    return [w[0], -w[1], -w[2]]


def vec(v):
    return [v.x, v.y, v.z]


def maxdiff(a, b):
    return max(abs(x - y) for x, y in zip(a, b))


# --- the graph ------------------------------------------------------------------------------------
put_tokens = sorted({k for kind, k in tokens if kind == "SampleKind.PUT" or kind.endswith("PUT")})
node_tokens = [t for t in put_tokens if t.split("/")[5] == "NN"]
report = {"tokens": put_tokens, "problems": []}
problems = report["problems"]
if len(node_tokens) != 1:
    problems.append("node tokens: %s" % node_tokens)
else:
    p = node_tokens[0].split("/")
    zid = p[2]
    want = "@ros2_lv/%d/%s/0/0/NN/%%/%s/navfuse" % (domain, zid, namespace.replace("/", "%") or "%")
    if node_tokens[0] != want:
        problems.append("node token %s, want %s" % (node_tokens[0], want))
    for topic, (ros_type, dds) in TOPICS.items():
        name = fq(topic)
        mine = [t for t in put_tokens if t.split("/")[5] == "MP" and t.split("/")[9] == name.replace("/", "%")]
        if len(mine) != 1:
            problems.append("publisher tokens for %s: %s" % (name, mine))
            continue
        q = mine[0].split("/")
        if q[:5] != ["@ros2_lv", str(domain), zid, "0", q[4]] or q[6:9] != ["%", namespace.replace("/", "%") or "%", "navfuse"]:
            problems.append("token prefix %s" % mine[0])
        if q[10] != dds or q[11] != type_hash(ros_type) or q[12] != "::,10:,:,:,," or len(q) != 13:
            problems.append("token topic part %s (hash %s)" % (mine[0], type_hash(ros_type)))

# --- the samples ----------------------------------------------------------------------------------
by_topic = {t: [] for t in TOPICS}
key_of = {fq_key: t for t, (rt, dds) in TOPICS.items()
          for fq_key in ["%d/%s/%s/%s" % (domain, fq(t).lstrip("/"), dds, type_hash(rt))]}
unknown_keys = set()
for key, payload, att, t_rx in samples:
    if key in key_of:
        by_topic[key_of[key]].append((payload, att))
    else:
        unknown_keys.add(key)
if unknown_keys:
    problems.append("samples on unexpected keys: %s" % sorted(unknown_keys))

err = {k: 0.0 for k in ("fix_latlon_deg", "fix_alt_m", "fix_cov", "odom_pos_m", "odom_rot", "ros_rpy_deg",
                        "odom_vel_mps", "odom_rate_radps", "odom_cov", "twist_cov", "imu_rot", "imu_rate_radps",
                        "imu_cov", "tf_pos_m", "tf_rot", "stamp_ns")}
flags = {"fix_status": 0, "frames": 0, "imu_no_acc": 0, "cov_type": 0, "encapsulation": 0}
offset_s = float(extra[extra.index("--stamp-offset-s") + 1]) if "--stamp-offset-s" in extra else 0.0
att_report = {}
for topic, (ros_type, dds) in TOPICS.items():
    got = by_topic[topic]
    seqs, gids, stamps_ok = [], set(), True
    for payload, att in got:
        if len(att) != 33 or att[16] != 16:
            problems.append("%s: attachment of %d bytes" % (topic, len(att)))
            break
        seqs.append(int.from_bytes(att[:8], "little", signed=True))
        ts = int.from_bytes(att[8:16], "little", signed=True)
        stamps_ok &= t_start <= ts <= t_end
        gids.add(att[17:])
    att_report[topic] = {"n": len(got), "seq_contiguous": seqs == list(range(1, len(seqs) + 1)),
                         "one_gid": len(gids) == 1, "source_stamps_in_run": stamps_ok}
    att_report[topic]["gid"] = next(iter(gids)).hex() if len(gids) == 1 else None

report["attachments"] = att_report
report["counts"] = {t: len(v) for t, v in by_topic.items()}
report["rows"] = len(rows)
n = min(len(v) for v in by_topic.values())
row_at = {round((r["t_s"] + offset_s) * 1e9): r for r in rows}
prev = None
first_rpy = None
unmatched = 0
for i in range(n):
    fix = store.deserialize_cdr(by_topic["navfuse/fix"][i][0], TOPICS["navfuse/fix"][0])
    odom = store.deserialize_cdr(by_topic["navfuse/odom"][i][0], TOPICS["navfuse/odom"][0])
    # The row a message came from, by its stamp (a decimated stream skips rows).
    row = row_at.get(odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec)
    if row is None:
        unmatched += 1
        continue
    imu = store.deserialize_cdr(by_topic["navfuse/imu"][i][0], TOPICS["navfuse/imu"][0])
    tf = store.deserialize_cdr(by_topic["/tf"][i][0], TOPICS["/tf"][0])
    flags["encapsulation"] += sum(by_topic[t][i][0][:4] != b"\x00\x01\x00\x00" for t in TOPICS)
    stamp = round((row["t_s"] + offset_s) * 1e9)
    for m in (fix, odom, imu, tf.transforms[0]):
        err["stamp_ns"] = max(err["stamp_ns"], abs(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec - stamp))
    flags["frames"] += not (odom.header.frame_id == "map" and odom.child_frame_id == "base_link"
                            and fix.header.frame_id == "base_link" and imu.header.frame_id == "base_link"
                            and tf.transforms[0].header.frame_id == "map"
                            and tf.transforms[0].child_frame_id == "base_link" and len(tf.transforms) == 1)
    # NavSatFix
    err["fix_latlon_deg"] = max(err["fix_latlon_deg"], abs(fix.latitude - row["lat_deg"]),
                                abs(fix.longitude - row["lon_deg"]))
    err["fix_alt_m"] = max(err["fix_alt_m"], abs(fix.altitude - row["alt_m"]))
    var_enu = [row["std_e_m"] ** 2, row["std_n_m"] ** 2, row["std_d_m"] ** 2]
    want_cov = [var_enu[0], 0, 0, 0, var_enu[1], 0, 0, 0, var_enu[2]]
    err["fix_cov"] = max(err["fix_cov"], maxdiff(list(fix.position_covariance), want_cov))
    flags["cov_type"] += fix.position_covariance_type != 2
    flags["fix_status"] += not (fix.status.status == (-1 if row["mode"] == "degraded" else 0)
                                and fix.status.service == 1)
    # Odometry: pose in ENU, attitude FLU -> ENU, twist in FLU.
    r = r_enu_flu(row)
    p = enu(row)
    err["odom_pos_m"] = max(err["odom_pos_m"], maxdiff(vec(odom.pose.pose.position), p))
    rq = r_of_quat(odom.pose.pose.orientation)
    err["odom_rot"] = max(err["odom_rot"], max(maxdiff(rq[i], r[i]) for i in range(3)))
    rpy = ros_rpy(odom.pose.pose.orientation)
    want_rpy = [row["roll_deg"], -row["pitch_deg"], wrap180(90.0 - row["yaw_deg"])]
    if first_rpy is None:
        first_rpy = {"navfuse_rpy_deg": [row["roll_deg"], row["pitch_deg"], row["yaw_deg"]], "ros_rpy_deg": rpy}
    err["ros_rpy_deg"] = max(err["ros_rpy_deg"], max(abs(wrap180(a - b)) for a, b in zip(rpy, want_rpy)))
    v_enu = [row["ve_mps"], row["vn_mps"], -row["vd_mps"]]
    rt = transpose(r)
    v_flu = [sum(rt[i][k] * v_enu[k] for k in range(3)) for i in range(3)]
    err["odom_vel_mps"] = max(err["odom_vel_mps"], maxdiff(vec(odom.twist.twist.linear), v_flu))
    w = rate_flu(prev, row)
    err["odom_rate_radps"] = max(err["odom_rate_radps"], maxdiff(vec(odom.twist.twist.angular), w))
    var_att = [math.radians(row[k]) ** 2 for k in ("std_roll_deg", "std_pitch_deg", "std_yaw_deg")]
    want6 = [0.0] * 36
    for k in range(3):
        want6[7 * k] = var_enu[k]
        want6[7 * (k + 3)] = var_att[k]
    err["odom_cov"] = max(err["odom_cov"], maxdiff(list(odom.pose.covariance), want6))
    var_v = [row["std_ve_mps"] ** 2, row["std_vn_mps"] ** 2, row["std_vd_mps"] ** 2]
    tw = [0.0] * 36
    for a_ in range(3):
        for b_ in range(3):
            tw[6 * a_ + b_] = sum(rt[a_][k] * rt[b_][k] * var_v[k] for k in range(3))
    err["twist_cov"] = max(err["twist_cov"], maxdiff(list(odom.twist.covariance), tw))
    # Imu
    ri = r_of_quat(imu.orientation)
    err["imu_rot"] = max(err["imu_rot"], max(maxdiff(ri[i], r[i]) for i in range(3)))
    err["imu_rate_radps"] = max(err["imu_rate_radps"], maxdiff(vec(imu.angular_velocity), w))
    err["imu_cov"] = max(err["imu_cov"], maxdiff(list(imu.orientation_covariance),
                                                 [var_att[0], 0, 0, 0, var_att[1], 0, 0, 0, var_att[2]]))
    flags["imu_no_acc"] += not (imu.linear_acceleration_covariance[0] == -1.0
                                and all(x == 0.0 for x in vec(imu.linear_acceleration)))
    # /tf
    t = tf.transforms[0].transform
    err["tf_pos_m"] = max(err["tf_pos_m"], maxdiff(vec(t.translation), p))
    rt_ = r_of_quat(t.rotation)
    err["tf_rot"] = max(err["tf_rot"], max(maxdiff(rt_[i], r[i]) for i in range(3)))
    prev = row

report["decoded"] = n
report["unmatched"] = unmatched
report["errors"] = err
report["flags"] = flags
report["first_attitude"] = first_rpy
report["bridge_stderr"] = run.stderr.strip().splitlines()[-1:]
print(json.dumps(report))
