# Ground-truth box of the drone in one camera image, projected from VICON by the simulator.
# Pixel coordinates, image origin at the top-left corner; x right, y down.
float32 x_min
float32 y_min
float32 x_max
float32 y_max
# True when any part of the drone projects into the image.
bool visible
# Fraction of the drone's projected area hidden by scene objects or the image border (0..1).
float32 occlusion
