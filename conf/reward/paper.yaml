# @package env
# The paper's shaped reward (the spec): +success_reward on reaching the goal, noop_reward for
# the no-op (and for an ignored invalid action without the mask), otherwise
# (D(s, g) - D(s', g)) / distance_scale with D the Hungarian-matched distance.
# Read into msrs_torchrl.envs.GoalReward (one field per key); choose with reward=<file name>.
distance_scale: 40.0    # shaped reward = (D(s,g) - D(s',g)) / distance_scale
success_reward: 10.0    # reward for reaching the goal
noop_reward: -1.0       # reward of the no-op (and of an ignored invalid action without the mask)
