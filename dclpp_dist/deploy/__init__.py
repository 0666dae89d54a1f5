"""A trained policy outside training: ONNX export and inference, the drive node that steers a
robot over the drive messages, and a simulated robot on the other end of them.
May import: sim, learning, runtime, evaluation, transport, config, errors."""
