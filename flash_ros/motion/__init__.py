"""Trajectories and goal inference: pure pursuit on a kinematic bicycle, the start state, the posterior."""
