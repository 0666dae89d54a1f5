# Zenoh access control for docker/compose.yaml (configs/zenoh/router-acl.json5): the router lets
# only the learner's user publish weights, control, the learner's status and its liveliness, and
# refuses sessions without a known user and password. Prepare a folder once, outside the tree:
#   mkdir -m 700 ~/dclpp-zenoh && cd ~/dclpp-zenoh
#   cp <repo>/configs/zenoh/learner.json5 <repo>/configs/zenoh/actor.json5 .
#   # choose two passwords; put them in place of CHANGE-ME in learner.json5 and actor.json5, and
#   # write zenoh-users.txt: `dclpp-learner:<password>` and `dclpp-actor:<password>`, one per line
#   chmod 600 *
# then start the stack with this file on top of compose.yaml:
#   DCLPP_ZENOH_DIR=~/dclpp-zenoh docker compose -p dclpp -f docker/compose.yaml \
#     -f docker/compose.acl.yaml up -d --scale actor=4
# Actors on other hosts join with their copy of actor.json5:
#   dclpp-dist actor --connect tcp/<docker-host>:7447 --zenoh-config actor.json5 --actors 8
# `status` needs it too: dclpp-dist status --connect tcp/<docker-host>:7447 --zenoh-config actor.json5
# The router is ours (`dclpp-dist router`); eclipse/zenoh:1.10.2 reads the same file (-c FILE).
services:
  router:
    command: ["router", "--listen", "tcp/0.0.0.0:7447",
              "--zenoh-config", "configs/zenoh/router-acl.json5"]
    volumes:
      - ${DCLPP_ZENOH_DIR:?set DCLPP_ZENOH_DIR to the folder of zenoh-users.txt}/zenoh-users.txt:/etc/dclpp/zenoh-users.txt:ro

  learner:
    command: ["learner", "--auto-resume", "--connect", "tcp/router:7447",
              "--listen", "tcp/127.0.0.1:0", "--run-dir", "/runs/${DCLPP_RUN_ID:-default}",
              "--run-id", "${DCLPP_RUN_ID:-default}",
              "--config", "${DCLPP_CONFIG:-configs/b0.yaml}",
              "--zenoh-config", "/etc/dclpp/learner.json5"]
    volumes:
      - runs:/runs
      - ${DCLPP_ZENOH_DIR:?set DCLPP_ZENOH_DIR}/learner.json5:/etc/dclpp/learner.json5:ro

  actor:
    command: ["actor", "--connect", "tcp/router:7447", "--actors", "1", "--actor-id-base", "auto",
              "--run-id", "${DCLPP_RUN_ID:-default}", "--config", "${DCLPP_CONFIG:-configs/b0.yaml}",
              "--zenoh-config", "/etc/dclpp/actor.json5"]
    volumes:
      - ${DCLPP_ZENOH_DIR:?set DCLPP_ZENOH_DIR}/actor.json5:/etc/dclpp/actor.json5:ro
