"""Flight-log readers and writers (ROS1 .bag, ROS2 .db3/.mcap, MCAP, PX4 ULog, CSV)."""
