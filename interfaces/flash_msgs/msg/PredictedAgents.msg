# Every agent of one input frame with its weighted trajectories (topic ~/output/objects).
# header: the input frame's stamp (copied byte-exact) and frame_id (the map frame).
std_msgs/Header header

PredictedAgent[] agents  # in increasing id order
