# The compose stack's smoke run (tests/integration/test_docker_stack.py): a small world, warm start
# over in seconds, checkpoints every 200 env steps, weights every second; never ends by itself.
#   DCLPP_CONFIG=configs/compose_smoke.yaml docker compose -f docker/compose.yaml up -d
scenario:
  n_obstacles: 4
  n_obstacles_consider_robot: 2
  max_steps: 40
run:
  env_steps: 100000000
  warmup_episodes: 2
  checkpoint_every_env_steps: 200
replay:
  capacity: 20000
transport:
  chunk_transitions: 10
  weights_every_updates: 10
  weights_every_s: 1.0
sac:
  batch_size: 32
