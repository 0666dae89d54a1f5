# Zenoh transport. For actors on other machines, listen on an address they can reach, e.g.
#   dclpp-dist learner --listen tcp/0.0.0.0:7447 --config configs/transport.yaml
transport:
  listen: tcp/127.0.0.1:7447
  connect: tcp/127.0.0.1:7447
  chunk_transitions: 50
  weights_every_updates: 200
  weights_every_s: 2.0
  wait_before_close_ms: 20000   # > Zenoh's 10 s lease; also how long a put can hold an actor after a partition
  learner_silent_s: 2.0         # actors wait while no control came from the learner for this long
  status_every_s: 1.0
  ingest_thread: false   # true: decode chunks on a thread of their own (slower under the GIL here)
  transitions_queue_bytes: 67108864   # received chunks waiting for the learner (64 MiB); full: actors wait
