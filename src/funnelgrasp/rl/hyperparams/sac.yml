# SAC on the finger, in RL Zoo's layout (see ppo.yml and docs/rl.md):
#   python -m rl_zoo3.train --algo sac --env UnderactuatedFingerFull-v0 \
#       --gym-packages funnelgrasp --conf-file src/funnelgrasp/rl/hyperparams/sac.yml
UnderactuatedFingerApproach-v0:
  env_kwargs:
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  vec_env_wrapper:
    - funnelgrasp.rl.rate.ActionRepeatVecEnv: {repeat: 10}
    - funnelgrasp.rl.rate.TensionRateVecEnv: {max_rate: 20.0}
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

UnderactuatedFingerFull-v0: &full
  env_kwargs:
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  vec_env_wrapper:
    - funnelgrasp.rl.rate.ActionRepeatVecEnv: {repeat: 10}
    - funnelgrasp.rl.rate.TensionRateVecEnv: {max_rate: 20.0}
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

# the bare id's task is "full": the same entry
UnderactuatedFinger-v0: *full
