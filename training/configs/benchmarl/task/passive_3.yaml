# passive-3 (baselines.tasks): the paper's 3-UAV starts with bearing-only sensors: passive tracking; position error over the approach stage
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: passive-3
overrides: {}
