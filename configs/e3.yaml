# Variant e3: direction + reciprocal sensor range
observation:
  variant: e3
