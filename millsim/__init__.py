"""millsim: CNC milling simulation with an exact embedded mesh Boolean engine."""
