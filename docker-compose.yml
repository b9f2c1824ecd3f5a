# uavmec distributed runtime: a Zenoh router, the twin, the cloud, K agents and a recorder, each in
# its own container of the one image the project's Dockerfile builds. Every command is a plain
# `uavmec ...` line (what you would type on a host); every service joins the router as a Zenoh client.
#
#   docker compose up --build            # run; the recorder writes /data/<run-id>.mcap
#   docker compose cp recorder:/data ./runs/compose
#   docker compose run --rm report       # summary.json, timeseries.csv, pictures from the recording
#   docker compose down                  # (-v also drops the data volume)
#
# No registry to pull python:3.11-slim from? scripts/docker/base-image.sh makes it offline (README).
#
# Configuration (environment or an .env file beside this one; defaults in brackets):
#   UAVMEC_RUN_ID [compose]    the run's key space uavmec/<run-id>/**
#   UAVMEC_UAVS   [3]          K: must equal the number of agent-<k> services (the twin refuses a run
#                              whose agents do not match, naming the odd one out)
#   UAVMEC_SLOTS  [1000]       slots to run
#   UAVMEC_SEED   [0]          root seed
#   UAVMEC_POLICY [learned]    learned (the shipped model; `--learn` in UAVMEC_TWIN_ARGS learns online) |
#                              coordinated | dqn (learns online) | greedy | random | hover
#   UAVMEC_ALLOC  [lyapunov]   lyapunov | even | edge | offload | maxload
#   UAVMEC_LOG    [INFO]       log level of every service
#   UAVMEC_ROUTER_PORT [7447]  host port the router is published on (a host-side observer, e.g.
#                              `uavmec record --connect tcp/127.0.0.1:7447 ...`, can join the run)
#   UAVMEC_GCS [host.docker.internal:14550]  where the twin streams every vehicle's MAVLink (UDP): by
#                              default port 14550 of the host, where QGroundControl listens, or
#                              `mavproxy.py --master=udpin:0.0.0.0:14550`
#   UAVMEC_JOIN_TIMEOUT [120]  seconds the twin waits for the cloud, every agent and the recorder
#   UAVMEC_RUN_ARGS  []        more arguments for the twin, the cloud and every agent, e.g. their
#                              clock: `--realtime --speed 4` (default: lock-step) or `--answer-timeout 30`
#   UAVMEC_TWIN_ARGS []        more twin arguments, e.g. `--map-every 8` or `--wait-for observer`
#
# Start order comes from health, not sleeps: the router is healthy once it listens, the twin once its
# Zenoh session is connected and its flight controllers' UDP ports are bound; the cloud, the agents and
# the recorder start after that and ask the twin for the run; the twin starts the run once all of them
# (and `--wait-for recorder`) are up, so nothing the run publishes is missed.
#
# Agents are explicit services, one per UAV id (agent-0 ... agent-2), not `deploy.replicas`: replicas
# of one service are identical containers and compose hands them no index, while each agent needs its
# own, stable UAV id (its key space uav/<k>/, its MAVLink system id k + 1, its vehicle port 14540 + k + 1).
# To fly K = 5: `scripts/docker/agents.sh 5 > docker-compose.override.yml` (agent-3, agent-4; compose
# reads that file by itself) and UAVMEC_UAVS=5.

x-uavmec: &uavmec
  image: uavmec:${UAVMEC_IMAGE_TAG:-latest}
  build:
    context: .
    dockerfile: Dockerfile
  environment:
    UAVMEC_LOG: ${UAVMEC_LOG:-INFO}
    # No Zenoh shared memory for the weight blobs: every container has its own /dev/shm, so no other
    # service could map a buffer, and the 64 MiB pool is locked memory, above a container's default
    # RLIMIT_MEMLOCK (8 MiB): it would fail with "Unable to create POSIX shm segment: OS error 12".
    UAVMEC_SHM: "off"
  volumes:
    - data:/data
  restart: "no"

# Healthy once the service's Zenoh session is connected to the router: a TCP connection to port
# 7447 (0x1D17 in /proc/net/tcp) in state ESTABLISHED (01).
x-joined: &joined
  test: ["CMD-SHELL", "grep -q ':1D17 01 ' /proc/net/tcp"]
  interval: 5s
  timeout: 3s
  retries: 3
  start_period: 120s

x-after-twin: &after-twin
  twin:
    condition: service_healthy

x-agent: &agent
  <<: *uavmec
  depends_on: *after-twin
  healthcheck: *joined
  restart: on-failure:3  # rejoins at the next path step; the twin hands its queue back

services:
  router:
    <<: *uavmec
    command: uavmec router --listen tcp/0.0.0.0:7447
    ports:
      - "${UAVMEC_ROUTER_PORT:-7447}:7447"
    healthcheck:
      # listening on 0.0.0.0:7447 (state 0A, LISTEN)
      test: ["CMD-SHELL", "grep -q ' 00000000:1D17 00000000:0000 0A ' /proc/net/tcp"]
      interval: 1s
      timeout: 3s
      retries: 30
    restart: unless-stopped

  twin:
    <<: *uavmec
    depends_on:
      router:
        condition: service_healthy
    # MAVLink: vehicle k (= agent id + 1) is a simulated flight controller on UDP 14540 + k, which
    # agent k - 1 flies; every vehicle's stream also goes to the ground station at UAVMEC_GCS.
    command: >-
      uavmec twin --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --uavs ${UAVMEC_UAVS:-3} --slots ${UAVMEC_SLOTS:-1000} --seed ${UAVMEC_SEED:-0}
      --policy ${UAVMEC_POLICY:-learned} --alloc ${UAVMEC_ALLOC:-lyapunov} --wait-for recorder
      --mavlink udp:0.0.0.0:14540 --gcs udpout:${UAVMEC_GCS:-host.docker.internal:14550}
      --join-timeout ${UAVMEC_JOIN_TIMEOUT:-120} ${UAVMEC_RUN_ARGS:-} ${UAVMEC_TWIN_ARGS:-}
    extra_hosts:
      - "host.docker.internal:host-gateway"
    healthcheck:
      # connected to the router, and vehicle 1's port 14541 (0x38CD in /proc/net/udp) bound
      test: ["CMD-SHELL", "grep -q ':1D17 01 ' /proc/net/tcp && grep -q ':38CD ' /proc/net/udp"]
      interval: 1s
      timeout: 3s
      retries: 120

  cloud:
    <<: *uavmec
    depends_on: *after-twin
    healthcheck: *joined
    command: >-
      uavmec cloud --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --save-model /data/${UAVMEC_RUN_ID:-compose}-model.pt
      --checkpoint /data/${UAVMEC_RUN_ID:-compose}-cloud.ckpt ${UAVMEC_RUN_ARGS:-}
    restart: on-failure:3  # rejoins the run under way from its checkpoint

  agent-0:
    <<: *agent
    command: >-
      uavmec agent --id 0 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --fc udpout:twin:14541 ${UAVMEC_RUN_ARGS:-}

  agent-1:
    <<: *agent
    command: >-
      uavmec agent --id 1 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --fc udpout:twin:14542 ${UAVMEC_RUN_ARGS:-}

  agent-2:
    <<: *agent
    command: >-
      uavmec agent --id 2 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --fc udpout:twin:14543 ${UAVMEC_RUN_ARGS:-}

  recorder:
    <<: *uavmec
    depends_on: *after-twin
    healthcheck: *joined
    command: >-
      uavmec record --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --out /data/${UAVMEC_RUN_ID:-compose}.mcap

  # Not started by `up`: `docker compose run --rm report` after the run.
  report:
    <<: *uavmec
    profiles: ["tools"]
    command: >-
      uavmec report /data/${UAVMEC_RUN_ID:-compose}.mcap --out /data/${UAVMEC_RUN_ID:-compose}-report

volumes:
  data:
