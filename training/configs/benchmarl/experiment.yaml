# BenchMARL experiment settings for our tasks: what training.benchmarl_train changes in
# BenchMARL's own base_experiment.yaml (every other field keeps BenchMARL's value).
# `--set key=value` on the command line overrides any field again.
#
# Budget: frames are env steps (one decision of a whole team); an approach/maneuver/random
# episode is 1500 decisions, so 16 envs x 1500 = one episode per env per batch.
max_n_frames: 1_200_000
on_policy_collected_frames_per_batch: 24_000
on_policy_n_envs_per_worker: 16
on_policy_minibatch_size: 2_000
on_policy_n_minibatch_iters: 24
off_policy_collected_frames_per_batch: 24_000
off_policy_n_envs_per_worker: 16
off_policy_memory_size: 1_000_000

# evaluation during training (BenchMARL's; the leaderboard scores on its own held-out seeds)
evaluation: true
evaluation_interval: 240_000
evaluation_episodes: 8
evaluation_deterministic_actions: true
render: false

# CPU machines, files only (no wandb account), a checkpoint at the end for the leaderboard
sampling_device: cpu
train_device: cpu
buffer_device: cpu
loggers: [csv]
create_json: true
checkpoint_interval: 0
checkpoint_at_end: true
keep_checkpoints_num: 1
