"""MuJoCo world, human motion, UAV model, renderer, faults and comms, closed loop."""
