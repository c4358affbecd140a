# SAC on UnderactuatedFinger-v0, in RL Zoo's layout (see ppo.yml).
UnderactuatedFinger-v0/approach:
  env_kwargs: {task: approach, action_mode: tendon}
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_starts: 5000
  buffer_size: 300000
  batch_size: 256
  train_freq: 16
  gradient_steps: 4
  gamma: 0.995
  learning_rate: !!float 3e-4
  policy_kwargs: {net_arch: [64, 64]}

UnderactuatedFinger-v0/full:
  env_kwargs: {task: full, action_mode: tendon}
  n_envs: 16
  n_timesteps: !!float 6e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_starts: 10000
  buffer_size: 600000
  batch_size: 256
  train_freq: 16
  gradient_steps: 4
  gamma: 0.998
  learning_rate: !!float 3e-4
  policy_kwargs: {net_arch: [64, 64]}
