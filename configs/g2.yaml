# Variant g2: clearance plus the oracle planar-motion triplet, eq. (8)
observation:
  variant: g2
