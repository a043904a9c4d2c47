# Parameters of `ros2 run taksie_sim_bridge node` (defaults). Use with
#   --ros-args --params-file $(ros2 pkg prefix taksie_sim_bridge)/share/taksie_sim_bridge/config/sim_bridge.yaml
sim_bridge:
  ros__parameters:
    seed: 0  # seed of the initial random scene
    gui: false  # open the PyBullet GUI
    real_time_factor: 1.0  # sim seconds per wall second; 0 = as fast as possible
    physics_rate: 240.0  # physics steps per sim second (Hz)
    control_rate: 120.0  # IK and joint limiting rate (Hz), divides physics_rate
    joint_states_rate: 30.0  # /joint_states rate (Hz)
    gripper_states_rate: 15.0  # /franka_gripper/joint_states rate (Hz)
    franka_states_rate: 120.0  # /franka/joint_states and broadcaster pose/twist rate (Hz), capped at physics_rate; the real robot runs 1 kHz
    scene_state_rate: 15.0  # /sim/scene_state and /sim/task_success rate (Hz)
    diagnostics_rate: 1.0  # /diagnostics rate (Hz); mode changes go out at once
    camera_rate: 30.0  # camera frames per sim second (Hz)
    camera_width: 200  # camera image width (px)
    camera_height: 200  # camera image height (px)
    camera_fov_deg: 52.0  # vertical field of view (deg)
    image_topic: "/camera/color/image_raw"  # camera image topic
    camera_info_topic: "/camera/color/camera_info"  # camera info topic
    camera_frame_id: "camera_color_optical_frame"  # camera frame
    wrist_camera: true  # render and publish the wrist camera (a D405 on the hand)
    wrist_camera_rate: 30.0  # wrist camera frames per sim second (Hz)
    wrist_camera_width: 96  # wrist camera image width (px)
    wrist_camera_height: 96  # wrist camera image height (px)
    wrist_camera_fov_deg: 58.0  # wrist camera vertical field of view (deg)
    wrist_image_topic: "/wrist_camera/color/image_raw"  # wrist camera image topic
    wrist_camera_info_topic: "/wrist_camera/color/camera_info"  # wrist camera info topic
    wrist_camera_frame_id: "wrist_camera_color_optical_frame"  # wrist camera frame
    max_linear_speed: 0.25  # TCP speed cap (m/s)
    max_angular_speed: 1.0  # TCP rotation speed cap (rad/s)
    max_target_jump: 0.3  # a pose target farther than this from the TCP is a reflex (m)
    max_contact_force: 60.0  # net external force that triggers a cartesian_reflex (N)
    contact_filter: 0.02  # time constant of the low-pass the contact force is judged on (s)
    pose_control: "impedance"  # how /target_pose is tracked: 'impedance' (CRISP, torques) or 'position' (IK, stiff joint motors)
    stiffness: 600.0  # Cartesian impedance: translational stiffness (N/m)
    rot_stiffness: 50.0  # Cartesian impedance: rotational stiffness (Nm/rad)
    twist_timeout: 0.1  # a twist older than this halts the arm (s)
    twist_noise: 0.0  # sim only (DART): std of a smooth velocity added to executed twists (m/s)
    twist_noise_tau: 0.3  # sim only: correlation time of that velocity (s)
