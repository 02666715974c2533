"""MuJoCo robots, references, data collection and the closed-loop runner."""
