# Training configuration for goal-conditioned discrete SAC + HER on the pivoting-cube lattice.
# Typed by msrs_torchrl.config.TrainConfig (types and ranges; no values): unknown keys and
# wrong types fail at start. Every value lives here, once: the paper's 4-module setting
# (Liu et al. 2025, Table 1 and the published code). A preset in conf/modules/ overrides only
# what differs from these values, so editing a value here changes every preset that keeps it.
defaults:
  - train_schema          # the structured schema (registered by msrs_torchrl.config)
  - _self_                # the values below, then the reward and the preset on top of them
  - reward: paper         # conf/reward/: paper (the spec's shaped reward) or sparse (no shaping)
  - modules: "4"          # preset: 4 and 6 (the paper), 8, 10, 14, 20 (ours), 3 (small, for tests)

seed: 0                   # seeds torch, the environments' generator and the replay buffer
device: cpu               # cpu, cuda or cuda:i; nothing requires a GPU
threads: 0                # torch intra-op threads (0: torch's default)
epochs: 500               # training epochs (the paper: 500 for 4 modules, 1200 for 6)
time_limit_min: 0         # stop after the first epoch that ends past this training wall time (minutes; 0: no limit)
gradient_steps_per_epoch: 40   # gradient steps after each epoch's collection (published code: 40)
compile: false            # torch.compile the loss (forward and backward) and the policy network: 20-30 s warm-up, see the README
resume: null              # a run directory to continue from its checkpoints/last.pt

env:
  num_modules: 4          # modules in the satellite
  max_steps: 16           # steps per episode (16 for 4 modules, 25 for 6)
  goal_sampler: growth    # growth: the paper's random growth; uniform: uniform over all shapes; mixed: either, 1/2 each
  start: line             # line: the paper's straight line along y; random: random configurations; mixed: either, 1/2 each
  episodes_per_goal: 10   # a new goal every this many episodes per environment (10 / 15)
  # distance_scale, success_reward, noop_reward: the reward's constants, from the reward group

collector:
  episodes_per_epoch: 200 # "batch number": parallel environments; frames per epoch = this x max_steps
  init_random_frames: 0   # uniformly random (valid) actions before the policy takes over
  workers: 1              # collector processes (TorchRL's MultiSyncCollector when > 1); each steps episodes_per_epoch / workers environments
  sync: true              # false: MultiAsyncCollector, each worker steps whole epochs while the updates run (weights one epoch old)

network:
  kind: mlp               # mlp: the paper's MLP over flat features; factorised: a module-factorised encoder (any n)
  hidden_sizes: [256, 256, 256]  # mlp: hidden layers of the actor and of each Q network
  layer_norm: true        # LayerNorm after each hidden linear layer (published code)
  inputs: absolute        # mlp: absolute: positions and goal cells; relative: adds goal-relative features
  width: 64               # factorised: token width (128: about 2.3x slower a gradient step)
  layers: 2               # factorised: transformer blocks
  heads: 4                # factorised: attention heads (must divide width)
  goal_neighbourhood: false  # factorised: goal tokens also see their 26 neighbouring cells (walled-in goal cells)
  init_from: null         # start from another run's networks (policy.pt or checkpoints/last.pt); factorised: from any module count

loss:
  gamma: 0.98             # discount
  tau: 0.005              # soft target update rate
  target_entropy_weight: 0.1  # target entropy = weight x log(number of actions)
  init_log_alpha: -2.0    # initial log of the entropy temperature (-2.0 / -1.0)
  actor_update_every: 2   # actor and alpha are updated every this many gradient steps
  target_update_every: 3  # target networks soft-updated every this many actor updates (3 / 5)
  actor_warmup_steps: 0   # critics only for the first this many gradient steps (for network.init_from a policy file: critics start from nothing)

optim:
  actor_lr: 9.0e-4        # Adam learning rate of the actor
  critic_lr: 9.0e-4       # Adam learning rate of the twin Q networks
  alpha_lr: 3.0e-4        # Adam learning rate of log alpha
  max_grad_norm: 0.0      # gradient-norm clipping (0: none)
  fused: true             # torch's fused Adam kernels (faster; same math up to float rounding)
  bf16: false             # bfloat16 autocast of the update's forward passes (weights and Adam stay float32)

buffer:
  size: 20000000          # replay capacity in transitions (capped at the run's total frames)
  batch_size: 512         # transitions per gradient step (512 / 256)
  slice_len: 16           # steps per sampled slice of one row (HER goals come from within the slice)

her:
  enabled: true           # hindsight experience replay
  ratio: 0.8              # fraction of sampled transitions relabelled (0.8 = 4 per original)
  strategy: future        # future, final or episode

mask:
  enabled: true           # invalid-action masking; false: invalid actions do nothing and cost -1
  in_loss: true           # also mask inside the loss (false: only while collecting, as published)

logger:
  backend: csv            # csv, tensorboard, wandb (offline, pip install -e '.[wandb]'), mlflow (local files, '.[mlflow]') or none
  exp_name: msrs_sac      # experiment name in the logs
  progress: true          # progress bar with the success rate

checkpoint:
  every: 50               # epochs between checkpoints (one is always written at the end, and on Ctrl-C / SIGTERM)
  every_min: 5            # also after the first epoch that ends this many minutes after the last checkpoint (0: by epochs only)
  save_buffer: false      # also save the replay buffer (large) so a resume keeps it (and continues exactly)

demos:                    # demonstrations from a planner (off by default: the paper has none)
  rows: 0                 # planner-played environments of max_steps steps, kept in their own buffer
  batch_fraction: 0.25    # share of every batch drawn from the demonstrations (whole slices)
  bc_weight: 0.0          # weight of a behaviour-cloning term on demonstrated actions in the actor loss
  planner: exact          # exact: shortest plans (to 9-10 modules); search: beam search with network.init_from's policy (any n)
  beam_width: 64          # search: beam width (a failed search retries once at 4x)

eval:
  goals: 200              # fresh goals for the greedy and sampled evaluation at the end of training

hydra:
  run:
    dir: ${msrs_run_dir:${resume},'outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}'}  # new runs: a new directory; resume=DIR: DIR
  output_subdir: ${msrs_output_subdir:${resume},'${now:%Y-%m-%d_%H-%M-%S}'}  # a resume keeps the run's .hydra/
