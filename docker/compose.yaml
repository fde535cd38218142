# zenohd + navfuse on the replayed sample flight + a logger printing every pose/heading/health as JSON.
# Not run here (no Docker engine on the development machines).
#
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml logs -f logger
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

volumes:
  recordings:
