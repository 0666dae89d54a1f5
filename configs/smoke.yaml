# A few-minute smoke run on a laptop: small world budget, frequent checkpoints.
scenario:
  max_steps: 200
run:
  env_steps: 2000
  warmup_episodes: 5
  checkpoint_every_env_steps: 1000
replay:
  capacity: 100000
