# Evaluation of a trained policy with the paper's test protocol (evaluate.py).
# Typed by msrs_torchrl.config.EvaluateConfig (types and ranges; the values are here): unknown keys and
# wrong types fail at start.
#   python evaluate.py checkpoint=outputs/.../policy.pt
defaults:
  - evaluate_schema       # the structured schema (registered by msrs_torchrl.config)
  - _self_                # the values below

checkpoint: ???           # policy.pt or checkpoints/last.pt written by train.py (required)
num_modules: null         # expected module count (null: the checkpoint's; modules=N also works); a mismatch is an error
rounds: 20                # test rounds (the paper: 20)
goals: 100                # goals per round (the paper: 100)
max_steps: null           # step limit per episode (null: the checkpoint's env.max_steps)
seed: 0                   # seeds the goals/starts and the sampled actions
protocol: paper           # paper: line start, random-growth goals; general: random starts, uniform goals (start != goal)
goal_sampler: null        # null: the protocol's; growth: the paper's random growth; uniform: uniform over all shapes
start: null               # null: the protocol's; line: the paper's straight line along y; random: random labelled configurations
pairs_file: null          # JSON list of {"start": [[x,y,z],...], "goal": [...]}: every round runs these pairs instead
modes: [sampled, greedy]  # sampled: drawn from the policy (published code); greedy: most probable valid action; also loop_free, guarded, opening, loop_free_sampled, guarded_sampled, opening_sampled, search
beam_width: 512           # beam of modes=[search] (policy-guided beam search, at most max_steps moves)
mask: null                # null: as trained; true: mask invalid actions; false: unmasked actor, invalid actions are no-ops
planner: true             # compare with the exact BFS planner's optimal number of moves (cached per distinct goal), up to 9 modules; above, with the lower bound
latency_goals: 10         # goals planned one at a time for the single-goal latency (0: skip)
figures: true             # draw the example reconfiguration (PNG and GIF) and the summary figure
planner_figure: true      # also draw the planner's shortest reconfiguration of the example goal
example: null             # index of the example goal in round 0 (null: the longest optimal plan the greedy policy solved)
out_dir: null             # where evaluation.json and the figures go (null: Hydra's run directory)
device: cpu               # cpu, cuda or cuda:i
threads: 0                # torch intra-op threads (0: torch's default)
progress: true            # progress bar over rounds

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}  # Hydra's run directory (the default out_dir)
  job:
    name: evaluate        # log file name (evaluate.log)
