# Variant b0, paper-exact eq. (5) (epsilon = 1e-8), with the critic's gradient clipped to a total
# L2 norm of 1000 before its Adam step. A candidate cure for paper-exact B0's collapse, off by
# default: phi can still reach 1e8, but the 1e16-1e19 gradients that overflowed the critic's Adam
# state are scaled down. Healthy critics show window-largest norms near 200 (median), E3 at most
# 506, B0-floor up to 3,100-8,000 in rare windows (results/*/logs/train/scalars/grad_norm_critic.csv).
observation:
  variant: b0
model:
  reciprocal_floor_m: 1.0e-8
sac:
  critic_max_grad_norm: 1000.0
