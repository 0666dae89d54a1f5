# A few-minute smoke run on a laptop: small world budget, frequent checkpoints.
scenario:
  max_steps: 200
run:
  env_steps: 2000
  warmup_episodes: 5
  checkpoint_every_env_steps: 1000
replay:
  capacity: 100000
model:
  # Eq. 5's floor at 1 cm (configs/b0_floor.yaml): with the paper's 1e-8 a b0 run can collapse
  # (non-finite critic state) in its first few hundred updates and stop; a smoke run checks the
  # install, not that.
  reciprocal_floor_m: 0.01
