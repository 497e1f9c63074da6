# MADDPG victim teams (sb3_marlsec.marl.MADDPG). Keyed by env name; `default` applies to every env and
# is overridden key by key. Algorithm keys are MADDPGConfig fields; run keys: n_timesteps, eval_freq,
# eval_episodes, checkpoint_freq, env_kwargs. Defaults start from the original settings (lr 1e-2,
# gamma 0.95, batch 1024, 2x64 units, tau 0.01, an update every 100 env steps).
default:
  n_timesteps: 1500000
  eval_freq: 50000
  eval_episodes: 100
  checkpoint_freq: 200000
  learning_rate: 0.01
  gamma: 0.95
  batch_size: 1024
  net_arch: [64, 64]
  tau: 0.01
  train_freq: 100
  gradient_steps: 1
  buffer_size: 1000000
  learning_starts: 25600
  max_grad_norm: 0.5
  actor_reg: 0.001
  n_envs: 8
simple_spread_v3:
  # tuned on this CPU (session 5): lr 1e-3 and 128x128 reached 1.27 occupied landmarks on validation at 2.65M
  # steps (seed 0) where lr 1e-2 and 64x64 (the original settings) peaked at 0.83 (2.25M) and drifted down.
  # Session 6's zoo team (1.579 on its test episodes) was this run resumed to 4.2M steps, then with
  # `--hp learning_rate=0.0003` to 4.85M. Session 13: twin critics with policy_delay 2 (MATD3) on the same
  # settings learn it faster (validation 1.38 at 1.65M steps vs 1.07 for seed 0 side by side); the zoo's team
  # since then is that run's best validation checkpoint at 3.55M steps (1.682 on its test episodes): see
  # zoo/maddpg/simple_spread_v3/README.md for the commands. Session 23: `--hp matmul_precision=medium` (bfloat16
  # products in the update, on a CPU with AMX/AVX512-BF16) with `--threads 2` reached 1.60 on validation at 3.05M
  # steps in 42.6 min as a lone run (float32: 57.0 min); left off here so that the zoo's command reproduces its team.
  # Session 24, on an AMD EPYC (AVX2, no bfloat16) with the narrow products transposed: this recipe as a lone
  # two-thread run read 1.599 at 3.3M steps (76.0 min) and 1.614 first at 3.6M (86.0 min, the last 0.3M on one
  # thread beside another run).
  train_freq: 20
  learning_rate: 0.001
  net_arch: [128, 128]
  twin_critics: true
  policy_delay: 2
  n_timesteps: 4000000
simple_adversary_v3:
  # Session 22: the critics also read the world state (critic_state: simple_adversary's observations carry no
  # velocity), with the original update rate, slow targets (tau 1e-3), twin critics and the team taken from the
  # target actors. Seed 0: validation 0.150 at 1.0M steps (the same without critic_state: 0.165-0.168 from 400k
  # on); the zoo's team since session 22 (0.166 on its 1000 test episodes). The zoo's team before it (sessions
  # 6-21, 0.223) came from `train_freq: 20` with the defaults above.
  n_timesteps: 1200000
  train_freq: 100
  tau: 0.001
  twin_critics: true
  team_from_target: true
  critic_state: true
