#!/bin/sh
# The node on the bundled sample flight, as on the aircraft but with fake sensors: simulate the S-turn
# flight, write its IMU and receiver bytes at real pace onto pseudo-terminals (pty/imu, pty/gnss), and
# run the node on them with the configuration given (default: a Zenoh client of the zenohd router).
# When the flight ends the node keeps running (coast, then degraded) until it is stopped.
set -eu
CONFIG="${1:-/etc/navfuse/node-docker.toml}"
navfuse sim --scenario s-turns --seed 1 --out flight
navfuse replay --imu flight/imu.csv --gnss flight/gnss.csv --to-pty pty &
# The links appear once the replay has created its pseudo-terminals; the node retries until then.
exec navfuse run --config "$CONFIG"
