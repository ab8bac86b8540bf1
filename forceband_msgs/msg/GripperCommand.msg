# A Robotiq 2F command in physical units (the gripper node maps it to POS/SPE/FOR registers).
std_msgs/Header header
float32 aperture_mm
float32 speed_mm_s
float32 force_limit_n
