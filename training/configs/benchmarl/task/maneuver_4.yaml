# maneuver-4 (baselines.tasks): 4 UAVs, the paper's manoeuvring target, Singer filter; position error over the whole episode
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: maneuver-4
overrides: {}
