# navfuse: multi-stage build. Not built here (no Docker engine on the development machines).
#   docker build -f docker/Dockerfile -t navfuse .
#   docker run --rm navfuse                      # the demo: simulate + replay the bundled sample flight
#   docker compose -f docker/compose.yaml up     # zenohd + the node on the replayed sample + a logger,
#                                                # the ROS 2 bridge and an MCAP recorder
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p navfuse -p navfuse-gimbal-example -p navfuse-mavlink -p navfuse-ros2 -p navfuse-foxglove --bins

FROM debian:bookworm-slim
# The node reads serial ports: its user is in dialout, as on the aircraft computer.
RUN useradd --system --create-home --home-dir /var/lib/navfuse --groups dialout navfuse \
 && install -d -o navfuse -g navfuse /var/lib/navfuse/recordings   # a named volume mounted here inherits the owner
COPY --from=build /src/target/release/navfuse /src/target/release/navfuse-gimbal \
     /src/target/release/navfuse-mavlink /src/target/release/navfuse-ros2 /src/target/release/navfuse-export /usr/local/bin/
COPY --from=build /src/config /etc/navfuse
COPY docker/replay-sample.sh /usr/local/bin/navfuse-replay-sample
USER navfuse
WORKDIR /var/lib/navfuse
ENTRYPOINT ["navfuse"]
CMD ["demo"]
