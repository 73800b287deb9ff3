# random-3 (baselines.tasks): 3 UAVs, randomised starts (2 km, 30°) and target (15 km): generalisation; position error over the whole episode
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: random-3
overrides: {}
