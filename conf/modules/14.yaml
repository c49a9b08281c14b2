# @package _global_
# 14 modules: the first stage past 10 of the curriculum over n with the module-factorised
# network. Start it from a 10-module run's training checkpoint (actor and critics):
# network.init_from=<10-module run>/checkpoints/last.pt. Started from the policy file
# pretrained/factorised10_paper.pt (no critics) it has collapsed once the actor updates, with
# fresh critics, with critics from the actor's logits and with optim.actor_lr=1e-4 alike
# (training success 92% -> 0-73% within 10 epochs): not a working recipe yet.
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
loss:
  init_log_alpha: -3.0    # alpha 0.05: a continued policy keeps its sharpness
  target_update_every: 5  # target update every 5 actor updates
checkpoint:
  every: 5                # epochs between checkpoints (an epoch takes tens of seconds here)
