# Override: every service on the host's network and every endpoint on loopback, never Docker's
# bridge (tests, single-host runs). The router listens on 127.0.0.1:$DCLPP_ROUTER_PORT (7447)
# and every other service connects there:
#   DCLPP_ROUTER_PORT=17447 docker compose -f docker/compose.yaml -f docker/compose.loopback.yaml \
#       up -d --scale actor=3
# The commands are compose.yaml's with the endpoints changed (tests/unit/test_docker.py checks it).
services:
  router:
    # compose.yaml's router publishes a port, which a host-network container cannot have
    # (docker-compose 1.29: '"host" network_mode is incompatible with port_bindings'), and an
    # override cannot remove a port: this router never starts, router-loopback stands in for it.
    network_mode: host
    scale: 0

  router-loopback:
    image: dclpp-dist:cpu
    init: true
    network_mode: host
    command: ["router", "--listen", "tcp/127.0.0.1:${DCLPP_ROUTER_PORT:-7447}"]
    restart: unless-stopped

  learner:
    network_mode: host
    command: ["learner", "--auto-resume", "--connect", "tcp/127.0.0.1:${DCLPP_ROUTER_PORT:-7447}",
              "--listen", "tcp/127.0.0.1:0", "--run-dir", "/runs/${DCLPP_RUN_ID:-default}",
              "--run-id", "${DCLPP_RUN_ID:-default}",
              "--config", "${DCLPP_CONFIG:-configs/b0.yaml}"]
    depends_on:
      - router-loopback

  actor:
    network_mode: host
    command: ["actor", "--connect", "tcp/127.0.0.1:${DCLPP_ROUTER_PORT:-7447}", "--actors", "1",
              "--actor-id-base", "auto", "--run-id", "${DCLPP_RUN_ID:-default}",
              "--config", "${DCLPP_CONFIG:-configs/b0.yaml}"]
    depends_on:
      - router-loopback
