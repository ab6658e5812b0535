# Every tracked object of one instant: the node's input with input_type flash.
std_msgs/Header header  # stamp = observation time, frame_id = the map frame
TrackedObject[] objects
