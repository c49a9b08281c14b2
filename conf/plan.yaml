# One reconfiguration plan from a start to a goal (plan.py).
# Typed by msrs_torchrl.config.PlanConfig (types and ranges; the values are here): unknown keys and
# wrong types fail at start.
#   python plan.py start=line goal=goal.json out=plan.json html=plan.html
defaults:
  - plan_schema           # the structured schema (registered by msrs_torchrl.config)
  - _self_                # the values below
  - override hydra/job_logging: none       # no log file, no output directory: plan.py writes only what it is asked to
  - override hydra/hydra_logging: none

start: null               # required: a JSON file ([[x, y, z], ...]), a CSV file (x,y,z per line) or a shape: line, growth, uniform, random
goal: null                # required, as start; the goal is placed relative to module 0 (start's first cell): it must contain that cell
method: auto              # auto: policy search (beam_widths), then bounded, then exact; exact: the optimum (A*); bounded: within 1.1 x the optimum, certified; search: one beam; rollout: loop-free greedy
num_modules: null         # module count where start and goal are both shapes (else: the file's; a mismatch is an error); modules=N also works
protocol: null            # which shipped model: paper (line starts), general (random starts); null: paper from the line, else general
checkpoint: null          # a policy file (policy.pt, checkpoints/last.pt) instead of the shipped model the registry names
seed: 0                   # seeds the random shapes (growth, uniform, random) and the sampled rollout modes' draws
beam_widths: null         # method=auto: the beams tried in turn before the exact planner; null: [512, 4096] to 13 modules, [64, 256] above
beam_width: 512           # method=search: the beam
max_moves: null           # the longest plan searched for (auto and search: the search depth; rollout: its steps; exact: its depth); null: 64, or the training horizon where longer (80 at 14 modules, 160 at 20), and twice that for rollout (then shortened: shortcut)
rollout_mode: opening_sampled  # method=rollout: how the policy picks each move: greedy, loop_free, guarded (walls in no empty goal cell), opening (guarded, and moves a wall away from a walled-in one first), guarded_sampled or opening_sampled (those two with each move drawn from the policy, seeded by seed); docs/evaluation.md
rollout_tries: null       # method=rollout, a sampled rollout_mode: episodes drawn at once (one batch), the first to reach the goal the plan (the shortest); null: 4 (1 for the ranked modes); experiments/rollout_tries.py measures what tries buy
shortcut: true            # the plan shortened through its own configurations (a move that joins two it passes through cuts out what lies between; planning.shortcut_plan), never longer; the plan's shortcut_cut and the printed line say how many moves it cut; false: the plan as the method made it
weight: 1.1               # method=bounded (and auto's fallback): the certified bound, length <= weight x optimum
exact_fallback: true      # method=auto: certified search (bounded, then A*, 120 s each) as the last resort (false: fail instead)
out: plan.json            # the plan: "actions" (global action indices) and "states" (the start, then the configuration after each move); null: none
figure: null              # a GIF (or PNG) of the reconfiguration, e.g. plan.gif; null: none
html: null                # a self-contained interactive viewer (no network needed), e.g. plan.html; null: none
threads: 1                # torch intra-op threads (0: torch's default); one plan's batches are small

hydra:
  run:
    dir: .                # relative paths are the current directory's
  output_subdir: null     # no .hydra record
