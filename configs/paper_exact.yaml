# The paper-exact profile (`--profile paper-exact`): eq. (5) with the paper's epsilon = 1e-8.
# The default floors d + alpha at 1 cm instead: with 1e-8 a return inside the footprint gives
# dphi/dalpha = -1e16 and the critic's Adam state can overflow in the PID warm start, which stops
# the run (`--set run.stop_on_nonfinite=false` lets it go on). Combines with --variant.
model:
  reciprocal_floor_m: 1.0e-8
