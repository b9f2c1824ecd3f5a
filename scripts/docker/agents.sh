#!/usr/bin/env sh
# Compose services for agents 3 .. K-1, to fly K UAVs with docker-compose.yml (which has agents 0..2):
#
#   scripts/docker/agents.sh 5 > docker-compose.override.yml    # compose reads this file by itself
#   UAVMEC_UAVS=5 docker compose up --build
#
# Each agent k is agent-0 of docker-compose.yml (image, volume, health, restart policy; the compose
# test checks they stay the same) with its own UAV id and its vehicle's MAVLink port on the twin,
# 14540 + k + 1. Whole definitions, not `extends`: docker-compose v1 cannot extend a service that
# has depends_on. K = 3 prints no services.
set -eu
k=${1:?usage: agents.sh K (K >= 3 UAVs)}
case "$k" in *[!0-9]*|'') echo "agents.sh: K must be a number, got $k" >&2; exit 2 ;; esac
[ "$k" -ge 3 ] || { echo "agents.sh: docker-compose.yml already has agents 0..2: K must be >= 3" >&2; exit 2; }
[ "$k" -le 250 ] || { echo "agents.sh: MAVLink system ids stop at 250: K must be <= 250" >&2; exit 2; }
[ "$k" -gt 3 ] || { echo "services: {}  # K = 3: docker-compose.yml has every agent"; exit 0; }
echo "# agents 3..$((k - 1)) for UAVMEC_UAVS=$k (made by scripts/docker/agents.sh $k)"
echo "services:"
i=3
while [ "$i" -lt "$k" ]; do
    cat <<YAML
  agent-$i:
    image: uavmec:\${UAVMEC_IMAGE_TAG:-latest}
    build: {context: ., dockerfile: Dockerfile}
    environment:
      UAVMEC_LOG: \${UAVMEC_LOG:-INFO}
      UAVMEC_SHM: "off"
    volumes:
      - data:/data
    depends_on: {twin: {condition: service_healthy}}
    healthcheck:
      test: ["CMD-SHELL", "grep -q ':1D17 01 ' /proc/net/tcp"]
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 120s
    restart: on-failure:3
    command: >-
      uavmec agent --id $i --run-id \${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --fc udpout:twin:$((14541 + i)) \${UAVMEC_RUN_ARGS:-}
YAML
    i=$((i + 1))
done
