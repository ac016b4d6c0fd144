# ESC status of all motors, as in mavros_msgs
std_msgs/Header header

mavros_msgs/ESCStatusItem[] esc_status
