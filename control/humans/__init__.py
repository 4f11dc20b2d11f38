"""Parametric models of the human partners in the simulated lab (leader and follower)."""
