# One policy action a_t = [p; r6D; g; f] (paper section 4), as the arm and the force controller consume it.
std_msgs/Header header
float64[3] position_m         # TCP position in the robot base frame
float64[6] rotation_6d        # first two columns of the TCP rotation matrix (continuous 6-D representation)
float32 aperture              # g: normalised gripper aperture, 1 = open, 0 = closed (below 0.05 = close command)
float32 force_n               # f: desired grip force, newtons
