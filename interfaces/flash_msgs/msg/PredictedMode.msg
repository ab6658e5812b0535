# One goal (manoeuvre hypothesis) of an agent: its posterior and its predicted trajectory.
uint8 FOLLOW_LANE=0
uint8 FOLLOW_OFFSET=1
uint8 CHANGE_LEFT=2
uint8 CHANGE_RIGHT=3
uint8 ENTER=4
uint8 EXIT=5

uint32 CONSTANT_VELOCITY_GOAL=4294967295  # goal id of the single mode of an off-map agent (and of method cv / da)

uint8 goal_type                        # FOLLOW_LANE ... EXIT
uint32 goal_id                         # stable across frames for the same agent and destination
int32 destination_lane                 # lane number the goal's route ends in; -1 for CONSTANT_VELOCITY_GOAL
float32 probability                    # posterior probability of the goal, in [0, 1]
builtin_interfaces/Duration time_step  # time between two points
TrajectoryPoint[] points               # points[i] is at header stamp + (i + 1) * time_step
