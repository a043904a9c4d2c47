"""PyBullet stand-in for the FR3 driver: the ROS-free core (`core`, `world`) and its node (`node`)."""
