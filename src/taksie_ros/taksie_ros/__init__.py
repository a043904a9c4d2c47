"""The ROS 2 layer every TaKSIE node uses: QoS profiles from the contract (`qos`), numpy -> message
builders (`convert`), parameter descriptors and the node main loop (`runtime`), and starting nodes
as processes the way `ros2 run` does (`launch`). Everything ROS-free lives in `taksie_common`."""
