# Truth boxes of one camera frame; header.stamp equals the frame's header.stamp.
std_msgs/Header header
uav_replay_msgs/TruthBox[] boxes
