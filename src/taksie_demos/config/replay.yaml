# Parameters of `ros2 run taksie_demos replay BAG [options]` (defaults). The command-line options
# (--rate, --loop, --topics, --remap, --clock/--no-clock, --clock-hz, --start-offset, --delay)
# override them; use with
#   --ros-args --params-file $(ros2 pkg prefix taksie_demos)/share/taksie_demos/config/replay.yaml
# `topics` (bag topics to play; unset: all) and `remap` (FROM:=TO rules) are string arrays,
# unset by default.
replay:
  ros__parameters:
    bag: ''  # rosbag2 directory (or .db3/.mcap file) to play; the BAG argument sets it
    rate: 1.0  # bag seconds per wall second
    loop: false  # start over at the end, until stopped
    clock: false  # publish /clock with the bag time
    clock_hz: 100.0  # /clock ticks per wall second
    start_offset: 0.0  # skip this many bag seconds from the start (s)
    delay: 0.0  # wall seconds to wait before the first message (s)
