"""Shared, ROS-free core of the TaKSIE node graph (plus the thin rclpy helpers in `ros`)."""
