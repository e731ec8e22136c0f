"""A small study spec that the spec-file tests share (experiments/paper.toml's layout): two configurations, one
experiment with one t-test and one difference, no reference numbers."""

TWO_CONFIGS = """
[configurations]
touch = { reward = "eps_delta", sensing = "binary" }
blind = { reward = "beta", sensing = "none" }

[aliases]
t = "touch"

[experiments.grip]
stats_key = "grip_stats"
configs = ["touch", "blind"]
labels = { sensed = "touch", unsensed = "blind" }
tests = [["sensed", "unsensed"]]
differences = [["sensed", "unsensed"]]
"""
