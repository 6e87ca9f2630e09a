"""Off-policy estimators: predict a target FSM's mean score from a behaviour FSM's traces."""
