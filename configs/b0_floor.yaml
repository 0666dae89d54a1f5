# Variant b0 with a physical floor of 1 cm on d + alpha in eq. (5) (the paper's epsilon is 1e-8).
# A deliberate, named change, off by default: it bounds phi at 100 and its derivative at 1e4, which
# keeps the critic from blowing up on returns inside the footprint (see results/README.md).
observation:
  variant: b0
model:
  reciprocal_floor_m: 0.01
