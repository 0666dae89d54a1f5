# A Zenoh router, one learner and N actors on one Docker host, all from the one image dclpp-dist:cpu:
#   docker/build.sh                       # or let `up --build` build it
#   docker compose -p dclpp -f docker/compose.yaml up -d --scale actor=4
# Debian's docker-compose 1.29 takes the same arguments (`docker-compose -p dclpp -f ...`).
# Environment: DCLPP_CONFIG (config file of learner and actors, default configs/b0.yaml; e.g.
# configs/compose_smoke.yaml), DCLPP_ROUTER_PORT (host port of the router, default 7447).
# Checkpoints, logs and replay land in the named volume `runs` (/runs/default in the learner); the
# learner runs with --auto-resume, so a restart, or `down` then `up`, continues the run from there
# (`down -v` deletes it). Actors on other hosts join through the router's published port:
#   dclpp-dist actor --connect tcp/<docker-host>:7447 --actors 8 --actor-id-base 1000
# The upstream router is a drop-in for ours: image eclipse/zenoh:1.10.2, command ["-l", "tcp/[::]:7447"].
x-dclpp-image: &dclpp-image
  # Every service names the same image and how to build it, so that none tries to pull it.
  image: dclpp-dist:cpu
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true

services:
  router:
    <<: *dclpp-image
    # The image's entrypoint is `dclpp-dist`; this is its argument list.
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "${DCLPP_ROUTER_PORT:-7447}:7447"
    restart: unless-stopped

  learner:
    <<: *dclpp-image
    # Reached through the router only: its own listener stays on its loopback.
    command: ["learner", "--auto-resume", "--connect", "tcp/router:7447",
              "--listen", "tcp/127.0.0.1:0", "--run-dir", "/runs/${DCLPP_RUN_ID:-default}",
              "--run-id", "${DCLPP_RUN_ID:-default}",
              "--config", "${DCLPP_CONFIG:-configs/b0.yaml}"]
    depends_on:
      - router
    volumes:
      - runs:/runs
    restart: on-failure
    # Time for the final checkpoint and the replay snapshot after SIGTERM.
    stop_grace_period: 2m

  actor:
    # Scaled with `--scale actor=N`: no container_name and no host ports, so replicas never clash.
    <<: *dclpp-image
    # `auto`: actor ids from host name and container id, distinct for every replica.
    command: ["actor", "--connect", "tcp/router:7447", "--actors", "1", "--actor-id-base", "auto",
              "--run-id", "${DCLPP_RUN_ID:-default}", "--config", "${DCLPP_CONFIG:-configs/b0.yaml}"]
    depends_on:
      - router
    restart: on-failure

volumes:
  runs: {}
