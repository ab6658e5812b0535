# One tracked object at the header stamp, in the header's frame (the map frame): the typed form of
# one row of the object table (flash_ros.data.codec). Vehicle centre, SI units.
uint8 CLASS_UNKNOWN=0
uint8 CLASS_MOTORCYCLE=1
uint8 CLASS_CAR=2
uint8 CLASS_TRUCK=3

float64 x            # m
float64 y            # m
float32 z            # m
float32 yaw          # rad
float32 vx           # m/s, map frame
float32 vy           # m/s
float32 length       # m
float32 width        # m
uint32 id            # stable while the object is tracked
uint8 object_class   # CLASS_*
