# Variant b0_prec: clearance with the power reciprocal of eq. (9)
observation:
  variant: b0_prec
