# @package _global_
# 6 modules: the paper's Table 1 and its published code.
# Only what differs from conf/config.yaml (the 4-module paper setting).
epochs: 1200              # training epochs
env:
  num_modules: 6          # modules
  max_steps: 25           # steps per episode
  episodes_per_goal: 15   # a new goal every 15 episodes
collector:
  episodes_per_epoch: 500 # episodes per epoch ("batch number")
buffer:
  size: 1000000           # 1e6 transitions
  batch_size: 256         # batch size (16 slices of 16 per batch)
loss:
  init_log_alpha: -1.0    # initial log alpha
  target_update_every: 5  # target update every 5 actor updates
