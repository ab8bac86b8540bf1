# Robotiq 2F gripper state as read over the URCap socket or Modbus RTU.
std_msgs/Header header
bool activated                # gSTA == 3 (activation complete)
uint8 position                # raw gPO 0..255
uint8 requested_position      # raw gPR echo 0..255
float32 aperture_mm           # position through the calibration
uint8 OBJECT_MOVING=0
uint8 OBJECT_CONTACT_OPENING=1
uint8 OBJECT_CONTACT_CLOSING=2
uint8 OBJECT_AT_POSITION=3
uint8 object_status           # gOBJ
bool object_detected          # object_status is 1 or 2
string fault                  # empty while the link is healthy, else what went wrong and what to do
