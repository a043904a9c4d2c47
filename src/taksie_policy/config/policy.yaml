# Parameters of `ros2 run taksie_policy node` (defaults). Use with
#   --ros-args --params-file $(ros2 pkg prefix taksie_policy)/share/taksie_policy/config/policy.yaml
policy:
  ros__parameters:
    checkpoint: "checkpoints/policy"  # a save_policy directory (config.json + model.safetensors)
    control_rate: 15.0  # commands per second (Hz); the policy was trained on 15 Hz episodes
    command_mode: "pose"  # pose: /target_pose (CRISP); twist: /servo_node/delta_twist_cmds (Servo)
    input_timeout: 0.5  # camera / joint states / pose older than this holds the arm (s)
    max_step: 0.015  # translation cap per control step (m)
    max_rotation: 0.06  # rotation cap per control step (rad)
    workspace_min: [0.15, -0.6, -0.16]  # workspace box in the base frame (m)
    workspace_max: [0.8, 0.6, 0.55]  # z: fr3.HOME's TCP is at 0.49, where chains start
    text_encoder: ""  # language checkpoints: CLIP directory; empty for MiniLM
    image_topic: "/camera/color/image_raw"
    wrist_image_topic: "/wrist_camera/color/image_raw"  # hand camera, for checkpoints that read it
    frame_id: "base"
    execution: "open_loop"  # whole chunks open-loop; average: the mean of the buffered chunks; latest
    horizon: 0  # open_loop: actions executed per chunk; 0: the whole chunk
    seed: 0
    noise: "fresh"  # fresh: new starting noise for every chunk; fixed: one from each hold (the start of a run) on
    gripper_samples: 1  # chunks sampled per prediction; their mean gripper value decides the gripper
    trigger: "camera"  # camera: step on the frames (every other of 30 Hz), pose at the frame's stamp; timer: newest inputs
    threads: 1  # torch CPU threads (0: torch's default)
