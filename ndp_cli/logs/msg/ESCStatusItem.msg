# ESC status (one motor), as in mavros_msgs
std_msgs/Header header

int32 rpm
float32 voltage
float32 current
