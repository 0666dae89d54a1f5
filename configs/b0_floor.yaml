# Variant b0 with eq. (5)'s floor at 1 cm: since session 12 this is the default for every variant
# (`--variant b0` gives the same run). Kept so that the commands of the runs in results/ that
# used it (b0floor_*) still work as written.
observation:
  variant: b0
model:
  reciprocal_floor_m: 0.01
