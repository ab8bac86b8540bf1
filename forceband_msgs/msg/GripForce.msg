# Fingertip force sensing on the gripper: per-sensor normal forces and the jaw normal (grip) force.
std_msgs/Header header        # stamp: time the sensors were read
float32 grip_force_n          # mean over the two jaws of the sum of each jaw's sensors
float32[] sensor_forces_n     # one normal force per fingertip sensor, in the order of the node's sensor list
