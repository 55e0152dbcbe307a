"""Scenarios: the closed loop (simulated world + controller + run log), the episode runner and the paper's three
scenarios."""
