# @package _global_
# 14 modules: the first stage past 10 of the curriculum over n with the module-factorised
# network, started from the shipped 10-module policy (pretrained/factorised10_paper.pt). That
# file has no critics, and from it the policy has collapsed once the actor updates (training
# success 92% -> 0-73% within 10 epochs) with fresh critics, with critics from the actor's
# logits and with optim.actor_lr=1e-4 alike. What holds it (docs/large-n.md): demonstrations
# planned by beam search with that same policy (demos.planner=search, 250 rows) and a
# behaviour-cloning term on them, with 400 critic-only steps and the smaller actor rate.
# Horizon: line -> growth goals need at least 40.6
# moves on average at 14 modules (46 at most, 200 goals, moves_lower_bound), so 80 steps give
# about 1.7x the longest bound, as 45 steps do at 10 modules (25 at most there).
# Only what differs from conf/config.yaml.
epochs: 1500              # training epochs
env:
  num_modules: 14         # modules
  max_steps: 80           # steps per episode (1.7x the largest lower bound)
  episodes_per_goal: 15   # a new goal every 15 episodes
collector:
  episodes_per_epoch: 250 # episodes per epoch (20,000 frames)
buffer:
  size: 1000000           # 1e6 transitions
  batch_size: 256         # batch size (16 slices of 16 per batch)
network:
  kind: factorised        # the module-factorised network, whose weights carry over from 10 modules
  init_from: pretrained/factorised10_paper.pt  # the 10-module policy (any n); its critics start from its logits
demos:
  rows: 250               # 250 environments of 80 steps planned by policy search (about 280 episodes)
  planner: search         # beam search with network.init_from's policy (exact search cannot run at 14)
  bc_weight: 1.0          # behaviour cloning on the searched moves, beside the SAC actor loss
optim:
  actor_lr: 1.0e-4        # a continued policy moves slowly (9e-4 collapsed it)
loss:
  init_log_alpha: -3.0    # alpha 0.05: a continued policy keeps its sharpness
  target_update_every: 5  # target update every 5 actor updates
  actor_warmup_steps: 400 # 400 critic-only gradient steps (10 epochs) before the actor moves
checkpoint:
  every: 5                # epochs between checkpoints (an epoch takes tens of seconds here)
