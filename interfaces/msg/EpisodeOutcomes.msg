# Outcomes of the episodes that finished during a collect or an evaluation.
uint32 goal_dim
float32[] goals               # (episodes, goal_dim) goal each episode was conditioned on
uint8[] success               # (episodes,) 1 if the goal was reached within the horizon
uint32[] lengths              # (episodes,) control steps
uint32[] goal_indices          # (episodes,) row of the request's goal set the episode was conditioned on
