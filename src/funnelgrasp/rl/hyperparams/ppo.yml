# PPO on UnderactuatedFinger-v0, in RL Zoo's layout: one file per algorithm, one
# entry per environment. The task is an environment keyword, so each task has its
# own entry, named <env id>/<task>; env_kwargs holds what gym.make would get.
# Actions are rescaled to [-1, 1] and observations normalised (VecNormalize).
UnderactuatedFinger-v0/approach:
  env_kwargs: {task: approach, action_mode: tendon}
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}

UnderactuatedFinger-v0/full:
  env_kwargs: {task: full, action_mode: tendon}
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  n_steps: 512
  batch_size: 2048
  n_epochs: 10
  gamma: 0.998
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
