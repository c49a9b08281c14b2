# @package _global_
# 3 modules: a small, fast preset for smoke tests and the learning test.
# Only what differs from conf/config.yaml (the 4-module paper setting).
epochs: 60                # training epochs
env:
  num_modules: 3          # modules
  max_steps: 10           # steps per episode
  episodes_per_goal: 5    # a new goal every 5 episodes
collector:
  episodes_per_epoch: 64  # episodes per epoch
buffer:
  size: 200000            # transitions
  batch_size: 256         # batch size
  slice_len: 8            # transitions per slice (32 slices per batch)
