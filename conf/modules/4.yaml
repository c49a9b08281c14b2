# @package _global_
# 4 modules: the paper's Table 1 and its published code.
epochs: 500               # training epochs
env:
  num_modules: 4          # modules
  max_steps: 16           # steps per episode
  episodes_per_goal: 10   # a new goal every 10 episodes
collector:
  episodes_per_epoch: 200 # episodes per epoch ("batch number")
buffer:
  size: 20000000          # 2e7 transitions (capped at the run's total frames)
  batch_size: 512         # batch size
  slice_len: 16           # one whole row (16 steps) per slice
loss:
  init_log_alpha: -2.0    # initial log alpha
  target_update_every: 3  # target update every 3 actor updates
