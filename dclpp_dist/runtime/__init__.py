"""The running system: the Actor core, learner and actor nodes driven by `poll()`, status
messages, and the thin process shells (spawn, supervise, resume, serial mode) around them.
May import: sim, learning, transport, config, errors, atomic. Never evaluation or deploy.

`learner_node` and `actor_node` are plain objects; the same nodes run in one process over
`LocalBus` (serial mode) or in separate processes over `ZenohBus`.
"""
