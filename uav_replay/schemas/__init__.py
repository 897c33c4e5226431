"""Message records, ROS 2 message definitions and the topic contract (the bottom layer)."""
