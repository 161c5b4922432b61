# mavarm as a BlueOS extension (BlueROV2's Raspberry Pi 4, aarch64). Build on the Pi or with
# buildx: docker buildx build --platform linux/arm64 -t mavarm/blueos:0.1.0 -f deploy/blueos/Dockerfile .
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin mavarm

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends libudev1 && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/mavarm /usr/local/bin/mavarm
# the default configuration, copied into the extension's volume on the first start; from then
# on the volume's copy is the one read (edit it there: the serial port, the arm, [web])
COPY config /usr/share/mavarm/config
VOLUME /var/lib/mavarm
WORKDIR /var/lib/mavarm
# the operator's page ([web] listen in config/mavarm.toml): BlueOS finds it by /register_service
EXPOSE 8088
CMD ["sh", "-c", "test -f /var/lib/mavarm/mavarm.toml || cp -r /usr/share/mavarm/config/. /var/lib/mavarm/; exec mavarm run --config /var/lib/mavarm/mavarm.toml"]

LABEL version="0.1.0"
LABEL type="device-integration"
LABEL tags='["manipulator", "robotic-arm", "mavlink", "control"]'
LABEL company='{"about": "Position/force control for underwater manipulators", "name": "mavarm"}'
LABEL requirements="core >= 1.1"
LABEL authors='[{"name": "mavarm", "email": ""}]'
# readme and links: URLs of the published repository's docs/web.md (to add with the repository)
# host networking for MAVLink (BlueOS's router on tcp 127.0.0.1:5777) and the Bravo's
# Ethernet; the serial adapters for the Reach arms and Dynamixel buses
LABEL permissions='{\
  "NetworkMode": "host",\
  "HostConfig": {\
    "Binds": ["/dev:/dev", "/usr/blueos/extensions/mavarm:/var/lib/mavarm"],\
    "Privileged": true,\
    "NetworkMode": "host"\
  }\
}'
