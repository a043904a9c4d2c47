"""Per-task motion plans for the scripted teleoperator, built from a few shared skills.

ROS-free. A plan is a list of `Waypoint`s for the TCP (position, yaw about the base z axis with
the hand pointing down, gripper width), planned once from the scene at the start of a
demonstration, as a person plans a motion from what they see; `operator.Operator` then steers the
TCP toward each waypoint in turn with a SpaceMouse-like twist. Every planner draws its own variety
from the rng: approach directions and heights, grasp points and grasp yaw, how far a joint is
moved, which side or face is pushed.

The shared skills: press the button, push the switch knob along y, grasp-and-pull the drawer knob
along x, push the drawer closed, move the sliding door by its handle along y, grasp and lift a
block top-down, place a held block onto a surface (the cabinet tray or the open drawer) and let
go, push a block along y from its side with the closed gripper, rotate a grasped block about z and
let go, stack one block on another, unstack, push a block off the desk's front edge into the open
drawer.

`arrange_scene` turns a random scene into one where a task makes sense and its motion is feasible
(the joint that must move has room, the block to handle lies where the hand can reach it, the
other blocks are out of the way), with the arm placed near the task, as where a previous task of a
long play session ended, or (`start='far'`) anywhere over the desk or at home, as where a chain
starts or a task elsewhere on the desk ended.

Geometry (base frame, from `taksie_sim_bridge.assets`; measured on the FR3 stand-in): the
fingertips reach `TIP` below the TCP; closed, the two fingers form a probe `PROBE_ALONG` in half
extent along the closing axis and `PROBE_ACROSS` across it; the hand body starts `HAND_BOTTOM`
above the TCP and spans `HAND_HALF` (across, along the closing axis).

Modules: `desk` (the hand's and the desk's geometry, waypoints, whether the hand fits), `moves`
(the moves every planner is built from), `articulated` and `blocks` (the planners, one module per
task family), `planners` (the catalogue: task -> plan), `scene` (reading a scene), `reach` (the
arm's kinematics) and `arrange` (start scenes).
"""

from .arrange import START_KINDS, Infeasible, arrange_scene, check_start
from .desk import Waypoint, tcp_quat
from .planners import plan
from .reach import start_tcp

__all__ = ['START_KINDS', 'Infeasible', 'Waypoint', 'arrange_scene', 'check_start', 'plan', 'start_tcp', 'tcp_quat']
