# Source me: the project venv plus the built workspace, as a ROS 2 user's shell would have them.
# (The ros-jazzy wheels make the venv an ament prefix; colcon's setup.bash adds the workspace.)
_taksie_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="$_taksie_root/venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
if [ -f "$_taksie_root/install/setup.bash" ]; then
  _taksie_u=$-; set +u  # colcon's setup files are not `set -u` safe
  source "$_taksie_root/install/setup.bash"
  case $_taksie_u in *u*) set -u;; esac
fi
unset _taksie_root _taksie_u
