# One agent: its state at the header stamp and one mode per hypothesised goal.
# A planner that wants the most likely path reads modes[0]; a safety layer reads every mode
# with its covariances. The mode probabilities of an agent sum to 1.
AgentState state

PredictedMode[] modes  # most probable first (ties: lower goal id first)
