"""Training the motion-profile experts: samples from recordings, the torch fit, scoring."""
