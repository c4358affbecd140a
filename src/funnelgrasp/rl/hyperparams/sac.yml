# SAC on UnderactuatedFinger-v0, in RL Zoo's layout (see ppo.yml and docs/rl.md).
UnderactuatedFinger-v0/approach:
  env_kwargs:
    task: approach
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  tension_rate: 20.0
  action_repeat: 10
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_starts: 10000
  buffer_size: 1000000
  batch_size: 256
  train_freq: 1
  gradient_steps: 2
  gamma: 0.99
  learning_rate: !!float 3e-4
  policy_kwargs: {net_arch: [64, 64]}

UnderactuatedFinger-v0/full:
  env_kwargs:
    task: full
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  tension_rate: 20.0
  action_repeat: 10
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  learning_starts: 10000
  buffer_size: 1000000
  batch_size: 256
  train_freq: 1
  gradient_steps: 2
  gamma: 0.99
  learning_rate: !!float 3e-4
  policy_kwargs: {net_arch: [64, 64]}
