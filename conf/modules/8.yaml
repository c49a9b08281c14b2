# @package _global_
# 8 modules: our extension, scaled from the 6-module preset.
# Only what differs from conf/config.yaml (the 4-module paper setting).
epochs: 1500              # training epochs
env:
  num_modules: 8          # modules
  max_steps: 36           # steps per episode
  episodes_per_goal: 15   # a new goal every 15 episodes
collector:
  episodes_per_epoch: 500 # episodes per epoch
buffer:
  size: 1000000           # 1e6 transitions
  batch_size: 256         # batch size (16 slices of 16 per batch)
loss:
  init_log_alpha: -1.0    # initial log alpha
  target_update_every: 5  # target update every 5 actor updates
