# A Zenoh router, one learner and N actors on one Docker host:
#   docker compose -p dclpp -f docker/compose.yaml up --build --scale actor=4
# Checkpoints and evaluations land in the named volume `runs` (/runs/default in the learner).
# Actors on other hosts join through the router's published port 7447:
#   dclpp-dist actor --connect tcp/<docker-host>:7447 --actors 8 --actor-id-base 1000
x-dclpp-image: &dclpp-image
  # Both our services name the same image and how to build it, so that neither tries to pull it.
  image: dclpp-dist:cpu
  build:
    context: ..
    dockerfile: docker/Dockerfile

services:
  router:
    # The router's minor version matches the eclipse-zenoh Python package (1.10.x).
    image: eclipse/zenoh:1.10.2
    command: ["-l", "tcp/[::]:7447"]
    init: true
    ports:
      - "7447:7447"
    restart: unless-stopped

  learner:
    <<: *dclpp-image
    # The image's entrypoint is `dclpp-dist`; this is its argument list.
    command: ["learner", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7448",
              "--run-dir", "/runs/default"]
    init: true
    depends_on:
      - router
    expose:
      - "7448"
    volumes:
      - runs:/runs
    restart: on-failure

  actor:
    # Scaled with `--scale actor=N`: no container_name and no host ports, so replicas never clash.
    <<: *dclpp-image
    # Container host names differ, so `auto` gives every replica its own actor ids.
    command: ["actor", "--connect", "tcp/router:7447", "--actors", "1", "--actor-id-base", "auto"]
    init: true
    depends_on:
      - router
      - learner
    restart: on-failure

volumes:
  runs: {}
