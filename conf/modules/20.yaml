# @package _global_
# 20 modules: the curriculum's stage after 14 (conf/modules/14.yaml), started from that stage's
# policy (pretrained/factorised14_paper.pt) with the recipe that held the policy at 14:
# demonstrations planned by the policy's own beam search, a behaviour-cloning term on them,
# critic-only steps first and a small actor rate (docs/large-n.md).
# Horizon: line -> growth goals need at least 86 moves on average at 20 modules
# (moves_lower_bound, 100 goals), so 160 steps (default_max_steps) give about 1.9x that.
# An episode is 160 steps of 20 modules, so an epoch of 100 episodes (16,000 frames) keeps an
# epoch near the length of the 14-module stage's. Only what differs from conf/config.yaml.
epochs: 1500              # training epochs
env:
  num_modules: 20         # modules
  max_steps: 160          # steps per episode (about 1.9x the mean lower bound)
  episodes_per_goal: 15   # a new goal every 15 episodes
collector:
  episodes_per_epoch: 100 # episodes per epoch (16,000 frames)
buffer:
  size: 1000000           # 1e6 transitions
  batch_size: 256         # batch size (16 slices of 16 per batch)
network:
  kind: factorised        # the module-factorised network, whose weights carry over from 14 modules
  init_from: pretrained/factorised14_paper.pt  # the 14-module stage's policy; its critics start from its logits
demos:
  rows: 100               # 100 environments of 160 steps planned by policy search
  planner: search         # beam search with network.init_from's policy (exact search cannot run at 20)
  bc_weight: 1.0          # behaviour cloning on the searched moves, beside the SAC actor loss
optim:
  actor_lr: 1.0e-4        # a continued policy moves slowly (9e-4 collapsed it at 14)
loss:
  init_log_alpha: -3.0    # alpha 0.05: a continued policy keeps its sharpness
  target_update_every: 5  # target update every 5 actor updates
  actor_warmup_steps: 400 # 400 critic-only gradient steps (10 epochs) before the actor moves
checkpoint:
  every: 5                # epochs between checkpoints
