# comms-4 (baselines.tasks): the paper's 4-UAV starts over lossy links (each message delivered with p = 0.7, within 100 km, 1 step late): decentralised fusion; mean position error of the UAVs' own filters over the approach stage
# The leaderboard's scenario and rules; `overrides` adds scenario fields on top (e.g. horizon: 200)
task: comms-4
overrides: {}
