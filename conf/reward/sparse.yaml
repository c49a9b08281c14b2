# @package env
# No shaping: only success and the no-op are rewarded (an ablation of the paper's shaping;
# hindsight relabelling then carries the learning signal). Same fields as paper.yaml.
distance_scale: .inf    # (D(s,g) - D(s',g)) / inf = 0: moves earn nothing
success_reward: 10.0    # reward for reaching the goal
noop_reward: -1.0       # reward of the no-op
