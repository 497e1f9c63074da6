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
  # MATD3 (twin critics, policy_delay 2), lr 1e-3, 128x128: the zoo team (commands in its card) is seed 0's
  # best validation checkpoint, 3.55M steps, 1.682 occupied landmarks on its test episodes.
  train_freq: 20
  learning_rate: 0.001
  net_arch: [128, 128]
  twin_critics: true
  policy_delay: 2
  n_timesteps: 4000000
simple_adversary_v3:
  # critic_state: the critics also read the world state (the observations carry no velocity); slow
  # targets, twin critics, team from the target actors. The zoo team, seed 0: validation 0.150, test 0.166.
  n_timesteps: 1200000
  train_freq: 100
  tau: 0.001
  twin_critics: true
  team_from_target: true
  critic_state: true
