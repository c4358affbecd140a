# PPO on UnderactuatedFinger-v0, in RL Zoo's layout: one file per algorithm, one
# entry per environment. The task is an environment keyword, so each task has its
# own entry, named <env id>/<task>; env_kwargs holds what gym.make would get.
# Observations are normalised (VecNormalize). Why the agent acts every 10 ms
# (action_repeat, on the env's 1 ms step), commands a tension rate (tension_rate,
# N/s) and is paid more for completing a phase (reward_weights): docs/rl.md,
# with the runs that decided it.
UnderactuatedFinger-v0/approach:
  env_kwargs:
    task: approach
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  tension_rate: 20.0
  action_repeat: 10
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}

UnderactuatedFinger-v0/full:
  env_kwargs:
    task: full
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  tension_rate: 20.0
  action_repeat: 10
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}
