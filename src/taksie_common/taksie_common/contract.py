"""The robot-facing contract: topics, message types and QoS of the FR3 driver stack.

Every node that talks to the arm takes its topic names and QoS from here, so that the sim bridge
and the real franka_ros2 stack are interchangeable by remapping alone. Plain data only: `ros.qos`
turns a `QosSpec` into an rclpy profile.
"""

from dataclasses import dataclass
from enum import Enum


class Reliability(Enum):
    RELIABLE = 'reliable'
    BEST_EFFORT = 'best_effort'


class Durability(Enum):
    VOLATILE = 'volatile'
    TRANSIENT_LOCAL = 'transient_local'


@dataclass(frozen=True)
class QosSpec:
    reliability: Reliability
    depth: int
    durability: Durability = Durability.VOLATILE


RELIABLE_10 = QosSpec(Reliability.RELIABLE, 10)
BEST_EFFORT_1 = QosSpec(Reliability.BEST_EFFORT, 1)
# Hz: the rate demonstrations are labelled at and the policy commands at (the paper's 15 Hz; real
# demos recorded at 30 Hz are downsampled to it). A policy checkpoint records the rate it was
# trained at and the policy node refuses to run at another.
CONTROL_RATE = 15.0

SENSOR_DATA = QosSpec(Reliability.BEST_EFFORT, 5)  # rclpy's qos_profile_sensor_data
LATCHED = QosSpec(Reliability.RELIABLE, 1, Durability.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class Stream:
    """One topic of the contract: where, what type, which QoS, how often (Hz, 0 = on event)."""

    topic: str
    msg_type: str
    qos: QosSpec
    rate_hz: float = 0.0


# What the robot publishes.
FRANKA_JOINT_STATES = Stream('/franka/joint_states', 'sensor_msgs/msg/JointState', RELIABLE_10)
JOINT_STATES = Stream('/joint_states', 'sensor_msgs/msg/JointState', RELIABLE_10, 30.0)
CURRENT_POSE = Stream('/franka_robot_state_broadcaster/current_pose',
                      'geometry_msgs/msg/PoseStamped', BEST_EFFORT_1)
DESIRED_EE_TWIST = Stream('/franka_robot_state_broadcaster/desired_end_effector_twist',
                          'geometry_msgs/msg/TwistStamped', BEST_EFFORT_1)
GRIPPER_JOINT_STATES = Stream('/franka_gripper/joint_states', 'sensor_msgs/msg/JointState',
                              RELIABLE_10, 15.0)
CAMERA_IMAGE = Stream('/camera/color/image_raw', 'sensor_msgs/msg/Image', SENSOR_DATA, 30.0)
CAMERA_INFO = Stream('/camera/color/camera_info', 'sensor_msgs/msg/CameraInfo', SENSOR_DATA, 30.0)
# The wrist camera: a RealSense D405 on the hand, its driver under its own namespace.
WRIST_IMAGE = Stream('/wrist_camera/color/image_raw', 'sensor_msgs/msg/Image', SENSOR_DATA, 30.0)
WRIST_INFO = Stream('/wrist_camera/color/camera_info', 'sensor_msgs/msg/CameraInfo', SENSOR_DATA,
                    30.0)
DIAGNOSTICS = Stream('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', RELIABLE_10, 1.0)

# What the robot's controllers accept.
TARGET_POSE = Stream('/target_pose', 'geometry_msgs/msg/PoseStamped', RELIABLE_10)
SERVO_TWIST = Stream('/servo_node/delta_twist_cmds', 'geometry_msgs/msg/TwistStamped', RELIABLE_10)
GRIPPER_WIDTH = Stream('/franka_gripper/width_command', 'std_msgs/msg/Float64', RELIABLE_10)

# Services (name, type).
GRIPPER_STOP = ('/franka_gripper/stop', 'std_srvs/srv/Trigger')
ERROR_RECOVERY = ('/franka/error_recovery', 'std_srvs/srv/Trigger')

# Semantics of the command contracts.
POSE_TARGET_CLIP = 0.1  # m: CRISP clips a target to this distance from the current pose
TWIST_TIMEOUT = 0.1  # s: MoveIt Servo halts on a command older than this

# The session: what a demonstration records beside the robot's topics.
INSTRUCTION = Stream('/instruction', 'std_msgs/msg/String', LATCHED)
EPISODE_METADATA = Stream('/episode/metadata', 'std_msgs/msg/String', LATCHED)  # JSON

# The TaKSIE graph's own topics.
COMMAND = Stream('/taksie/command', 'std_msgs/msg/String', LATCHED)  # the language command
SUBGOAL = Stream('/taksie/subgoal', 'sensor_msgs/msg/Image', LATCHED)  # the subgoal in force
# JSON beside each subgoal: index, instruction, episode, stamp (= the subgoal image's), reason
SUBGOAL_INFO = Stream('/taksie/subgoal_info', 'std_msgs/msg/String', LATCHED)
SUBGOAL_REQUEST = Stream('/taksie/subgoal_request', 'std_msgs/msg/String', RELIABLE_10)  # JSON
PROGRESS = Stream('/taksie/progress', 'std_msgs/msg/Float32', RELIABLE_10)  # similarity to it
ESTOP = Stream('/taksie/estop', 'std_msgs/msg/Bool', LATCHED)  # True: the policy halts and holds

# Sim-only interfaces, all under /sim (JSON in std_msgs/String, see taksie_common.scene_state).
SIM_RESET = Stream('/sim/reset', 'std_msgs/msg/String', RELIABLE_10)
SIM_SCENE_STATE = Stream('/sim/scene_state', 'std_msgs/msg/String', LATCHED, 15.0)
SIM_TASK = Stream('/sim/task', 'std_msgs/msg/String', RELIABLE_10)
SIM_TASK_SUCCESS = Stream('/sim/task_success', 'std_msgs/msg/String', LATCHED, 15.0)
CLOCK = Stream('/clock', 'rosgraph_msgs/msg/Clock', QosSpec(Reliability.RELIABLE, 1))

# What one demonstration bag holds: cameras, robot state, the commands sent, language, metadata.
RECORDED = (CAMERA_IMAGE, CAMERA_INFO, WRIST_IMAGE, WRIST_INFO, JOINT_STATES, CURRENT_POSE,
            GRIPPER_JOINT_STATES, TARGET_POSE, SERVO_TWIST, GRIPPER_WIDTH, INSTRUCTION,
            EPISODE_METADATA)

ROBOT_PUBLISHES = (FRANKA_JOINT_STATES, JOINT_STATES, CURRENT_POSE, DESIRED_EE_TWIST,
                   GRIPPER_JOINT_STATES, CAMERA_IMAGE, CAMERA_INFO, WRIST_IMAGE, WRIST_INFO,
                   DIAGNOSTICS)
ROBOT_SUBSCRIBES = (TARGET_POSE, SERVO_TWIST, GRIPPER_WIDTH)
SIM_PUBLISHES = (SIM_SCENE_STATE, SIM_TASK_SUCCESS, CLOCK)
SIM_SUBSCRIBES = (SIM_RESET, SIM_TASK)
