"""The learned parts every TaKSIE node shares (ROS-free)."""
