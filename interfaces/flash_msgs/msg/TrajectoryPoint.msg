# One predicted step of a trajectory, in the header's frame.
float64 x       # m
float64 y       # m
float32 yaw     # rad, heading of travel
float32 speed   # m/s
float32 cov_xx  # m^2, position covariance (the 2-D Gaussian of the predicted position)
float32 cov_xy  # m^2
float32 cov_yy  # m^2
float32 t       # s after the header stamp
