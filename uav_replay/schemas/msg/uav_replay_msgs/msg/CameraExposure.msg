# Per-frame exposure of a camera, published alongside every image (same header.stamp).
std_msgs/Header header
# ISO speed (sensor gain). iPhone XS range is about 24..2304; the simulator may exceed it.
float32 iso
# Exposure (shutter) time in seconds.
float32 exposure_time
