# Variant b0: direction + reciprocal footprint clearance (the paper default)
observation:
  variant: b0
