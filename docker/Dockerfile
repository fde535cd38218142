# navfuse: multi-stage build. Not built here (no Docker engine on the development machines).
#   docker build -f docker/Dockerfile -t navfuse .
#   docker run --rm navfuse                      # the demo: simulate + replay the bundled sample flight
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin navfuse

FROM debian:bookworm-slim
RUN useradd --system --home /var/lib/navfuse navfuse
COPY --from=build /src/target/release/navfuse /usr/local/bin/navfuse
COPY --from=build /src/config /etc/navfuse
USER navfuse
ENTRYPOINT ["navfuse"]
CMD ["demo"]
