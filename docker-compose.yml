# uavmec distributed runtime: a Zenoh router, the twin, the cloud, K agents and a recorder, each in
# its own container of the one image the project's Dockerfile builds. Every command is a plain
# `uavmec ...` line (what you would type on a host); every service joins the router as a Zenoh client.
#
#   docker compose up --build            # run; the recorder writes /data/<run-id>.mcap
#   docker compose cp recorder:/data ./runs/compose
#   docker compose run --rm report       # summary.json, timeseries.csv, pictures from the recording
#   docker compose down
#
# Configuration (environment or an .env file beside this one; defaults in brackets):
#   UAVMEC_RUN_ID [compose]    the run's key space uavmec/<run-id>/**
#   UAVMEC_UAVS   [3]          K: must equal the number of agent-<k> services below
#   UAVMEC_SLOTS  [1000]       slots to run
#   UAVMEC_SEED   [0]          root seed
#   UAVMEC_POLICY [dqn]        dqn | random | greedy | hover
#   UAVMEC_ALLOC  [lyapunov]   lyapunov | even | edge | offload | maxload
#   UAVMEC_LOG    [INFO]       log level of every service
#   UAVMEC_ROUTER_PORT [7447]  host port the router is published on (a host-side ground station or
#                              `uavmec record --connect tcp/127.0.0.1:7447` can join the run)
#
# Agents are explicit services, one per UAV id (agent-0 ... agent-2), not `deploy.replicas`: replicas
# of one service are identical containers and compose hands them no index, while each agent needs its
# own, stable UAV id (its key space uav/<k>/, its MAVLink system id k + 1). To fly K = 4, add
#   agent-3: {<<: *agent, command: uavmec agent --id 3 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447}
# and set UAVMEC_UAVS=4. The twin starts the run once the cloud, every agent and the recorder
# (`--wait-for recorder`) are up, so nothing the run publishes is missed.

x-uavmec: &uavmec
  image: uavmec:${UAVMEC_IMAGE_TAG:-latest}
  build:
    context: .
    dockerfile: Dockerfile
  environment:
    UAVMEC_LOG: ${UAVMEC_LOG:-INFO}
  volumes:
    - data:/data
  depends_on:
    - router
  restart: "no"

x-agent: &agent
  <<: *uavmec
  restart: on-failure:3  # rejoins at the next path step; the twin hands its queue back

services:
  router:
    <<: *uavmec
    depends_on: []
    command: uavmec router --listen tcp/0.0.0.0:7447
    ports:
      - "${UAVMEC_ROUTER_PORT:-7447}:7447"
    restart: unless-stopped

  twin:
    <<: *uavmec
    command: >-
      uavmec twin --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --uavs ${UAVMEC_UAVS:-3} --slots ${UAVMEC_SLOTS:-1000} --seed ${UAVMEC_SEED:-0}
      --policy ${UAVMEC_POLICY:-dqn} --alloc ${UAVMEC_ALLOC:-lyapunov} --wait-for recorder

  cloud:
    <<: *uavmec
    command: >-
      uavmec cloud --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --save-model /data/${UAVMEC_RUN_ID:-compose}-model.pt
      --checkpoint /data/${UAVMEC_RUN_ID:-compose}-cloud.ckpt
    restart: on-failure:3  # rejoins the run under way from its checkpoint

  agent-0:
    <<: *agent
    command: uavmec agent --id 0 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447

  agent-1:
    <<: *agent
    command: uavmec agent --id 1 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447

  agent-2:
    <<: *agent
    command: uavmec agent --id 2 --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447

  recorder:
    <<: *uavmec
    command: >-
      uavmec record --run-id ${UAVMEC_RUN_ID:-compose} --connect tcp/router:7447
      --out /data/${UAVMEC_RUN_ID:-compose}.mcap

  # Not started by `up`: `docker compose run --rm report` after the run.
  report:
    <<: *uavmec
    depends_on: []
    profiles: ["tools"]
    command: >-
      uavmec report /data/${UAVMEC_RUN_ID:-compose}.mcap --out /data/${UAVMEC_RUN_ID:-compose}-report
