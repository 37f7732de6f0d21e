"""Measuring policies: the Meta-World suite through lerobot-eval (suite), prediction quality on dataset
frames (offline), the pose controller driven by perfect predictions (controller_oracle)."""
