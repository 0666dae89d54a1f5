"""Thin shells around the core objects: nodes that talk to a bus, processes, the supervisor.

`learner_node` and `actor_node` are plain objects driven by `poll()`; the same nodes run in
one process over `LocalBus` (serial mode) or in separate processes over `ZenohBus`.
"""
