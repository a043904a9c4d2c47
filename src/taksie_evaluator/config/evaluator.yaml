# Parameters of `ros2 run taksie_evaluator node` (defaults).
evaluator:
  ros__parameters:
    delta: 0.96  # similarity at which a subgoal counts as reached (paper: 0.96)
    lambda: 20  # control steps a subgoal may be held before a new one (paper: 20)
    control_rate: 15.0  # control steps per second (Hz)
    encoder: "checkpoints/representation"  # trained encoder; empty to use kind (and weights)
    kind: "pixels"  # without encoder: pixels, or r3m / liv with weights
    weights: ""  # published R3M or LIV .pt file
    image_topic: "/camera/color/image_raw"
    threads: 1  # torch CPU threads (0: torch's default)
