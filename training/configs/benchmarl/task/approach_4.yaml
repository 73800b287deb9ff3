# approach-4 (baselines.tasks): the paper's 4-UAV starts, constant-velocity target; position error over the approach stage
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: approach-4
overrides: {}
