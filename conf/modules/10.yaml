# @package _global_
# 10 modules: our extension, the 8-module preset at 4.5 steps per module. Meant as the last
# stage of a curriculum over n with the module-factorised network: start it from an 8-module
# run, network.init_from=<8-module run>/checkpoints/last.pt (an MLP would have to learn
# 481 actions from nothing). Only what differs from conf/config.yaml.
epochs: 1500              # training epochs
env:
  num_modules: 10         # modules
  max_steps: 45           # steps per episode (4.5 per module, as at 8)
  episodes_per_goal: 15   # a new goal every 15 episodes
collector:
  episodes_per_epoch: 500 # episodes per epoch
buffer:
  size: 1000000           # 1e6 transitions
  batch_size: 256         # batch size (16 slices of 16 per batch)
network:
  kind: factorised        # the module-factorised network, whose weights carry over from 8 modules
loss:
  init_log_alpha: -3.0    # alpha 0.05: a continued policy keeps its sharpness (-1 flattened one at 8)
  target_update_every: 5  # target update every 5 actor updates
