# zenohd + navfuse on the replayed sample flight + a logger printing every pose/heading/health as JSON,
# the ROS 2 bridge (a ROS 2 machine whose rmw_zenoh connects to this zenohd on port 7447 sees the
# `navfuse` node and its topics) and an MCAP recorder of the node's topics (written, finished at
# `docker compose down`, into the `recordings` volume). Not run here (no Docker engine on the
# development machines).
#
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml logs -f logger
#   docker compose -f docker/compose.yaml --profile gimbal up   # also MAVLink to $GIMBAL_UDP
#
# The node's raw recording lands in the `recordings` volume (replay it with
# `navfuse replay --recording …`). On the aircraft, run the image with the serial devices instead:
#   docker run --device /dev/ttyUSB0 --device /dev/ttyACM0 -v ./node.toml:/etc/navfuse/node.toml navfuse run --config /etc/navfuse/node.toml
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]
    restart: unless-stopped

  navfuse:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: navfuse:latest
    depends_on: [zenohd]
    entrypoint: ["navfuse-replay-sample", "/etc/navfuse/node-docker.toml"]
    volumes:
      - recordings:/var/lib/navfuse/recordings
    stop_signal: SIGTERM        # the node flushes its recording and publishes a last `degraded` pose
    stop_grace_period: 10s
    restart: on-failure

  logger:
    image: navfuse:latest
    depends_on: [zenohd, navfuse]
    command: ["echo", "--zenoh-config", "/etc/navfuse/zenoh-client.json5", "--json"]
    restart: on-failure

  ros2:
    image: navfuse:latest
    depends_on: [zenohd, navfuse]
    entrypoint: ["navfuse-ros2", "--node", "navfuse", "--zenoh-config", "/etc/navfuse/zenoh-client.json5"]
    environment: { ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}" }
    restart: on-failure

  mcap:
    image: navfuse:latest
    depends_on: [zenohd, navfuse]
    entrypoint: ["navfuse-export", "--node", "navfuse", "--zenoh-config", "/etc/navfuse/zenoh-client.json5",
                 "--mcap", "/var/lib/navfuse/recordings/live.mcap"]
    volumes:
      - recordings:/var/lib/navfuse/recordings
    stop_signal: SIGTERM        # the recorder finishes the MCAP file (summary and index) and exits
    stop_grace_period: 10s
    restart: "no"

  mavlink:
    profiles: ["gimbal"]
    image: navfuse:latest
    depends_on: [zenohd, navfuse]
    entrypoint: ["navfuse-mavlink", "--node", "navfuse", "--zenoh-config", "/etc/navfuse/zenoh-client.json5",
                 "--udp", "${GIMBAL_UDP:-host.docker.internal:14550}"]
    extra_hosts: ["host.docker.internal:host-gateway"]
    restart: on-failure

volumes:
  recordings:
