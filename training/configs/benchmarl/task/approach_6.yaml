# approach-6 (baselines.tasks): 6 UAVs on the paper's start line (3 km apart), constant-velocity target; position error over the approach stage
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: approach-6
overrides: {}
