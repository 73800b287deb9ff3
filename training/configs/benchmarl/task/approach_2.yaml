# approach-2 (baselines.tasks): the paper's 2-UAV starts, constant-velocity target; position error over the approach stage
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: approach-2
overrides: {}
