# The TaKSIE graph on the sim: `tools/ros2run taksie_bringup graph sim` (from the repository root,
# where the checkpoint paths point). Swap the sim bridge for the real FR3 driver by removing it and
# remapping the policy's topics (README, "The real FR3").
nodes:
  - name: sim_bridge
    package: taksie_sim_bridge
    executable: node
    parameters:
      camera_width: 96  # the demos' camera
      camera_height: 96
      real_time_factor: 1.0
  - name: generator
    package: taksie_generator
    executable: node
    parameters:
      use_sim_time: true
      checkpoint: checkpoints/generator
      encoder: checkpoints/representation
  - name: evaluator
    package: taksie_evaluator
    executable: node
    parameters:
      use_sim_time: true
      encoder: checkpoints/representation
      lambda: 30  # as evaluate's taksie (methods.GENERATED): generated subgoals one waypoint
      delta: 0.98  # interval ahead (26 steps; the paper's 20 fits its 16); README, the generator
  - name: policy
    package: taksie_policy
    executable: node
    parameters:
      use_sim_time: true
      checkpoint: checkpoints/policy
