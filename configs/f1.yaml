# Variant f1: clearance gated by radial-motion rollouts, eqs. (6)-(7)
observation:
  variant: f1
