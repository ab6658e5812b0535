# An agent's state at the frame stamp, in the header's frame (the map frame).
uint8 CLASS_UNKNOWN=0
uint8 CLASS_MOTORCYCLE=1
uint8 CLASS_CAR=2
uint8 CLASS_TRUCK=3

float64 x            # m, vehicle centre (float64: UTM-size coordinates keep millimetres)
float64 y            # m
float32 z            # m
float32 yaw          # rad, the object's heading as received
float32 vx           # m/s, map frame, as received
float32 vy           # m/s
float32 speed        # m/s, the predictor's causal estimate from the recent positions
float32 accel        # m/s^2, longitudinal, the predictor's causal estimate (0 without history)
float32 length       # m
float32 width        # m
uint32 id            # the input's object id (stable while the object is tracked)
int32 lane           # map lane index the agent is on; -1 = off the map
uint8 object_class   # CLASS_*
bool off_map         # true: no lane here, the agent got the constant-velocity fallback (one mode)
