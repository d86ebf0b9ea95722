"""Estimation: mocap + IMU fusion into the state the controllers need (pure, no I/O)."""
