# PPO on the finger, in RL Zoo's layout: one file per algorithm, one entry per
# environment id (UnderactuatedFingerApproach-v0, UnderactuatedFingerFull-v0;
# the bare UnderactuatedFinger-v0, whose task is "full", shares the full task's
# entry). RL Zoo reads it unchanged:
#   python -m rl_zoo3.train --algo ppo --env UnderactuatedFingerFull-v0 \
#       --gym-packages funnelgrasp --conf-file src/funnelgrasp/rl/hyperparams/ppo.yml
# and so does `funnelgrasp train --algo ppo --task full`. env_kwargs holds what
# gym.make gets. The agent acts every 10 ms on the env's 1 ms step
# (ActionRepeatVecEnv) and commands a tension rate in N/s (TensionRateVecEnv),
# both SB3 VecEnv wrappers; observations are normalised (VecNormalize); it is
# paid more for completing a phase (reward_weights). Why: docs/rl.md, with the
# runs that decided it.
UnderactuatedFingerApproach-v0:
  env_kwargs:
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  vec_env_wrapper:
    - funnelgrasp.rl.rate.ActionRepeatVecEnv: {repeat: 10}
    - funnelgrasp.rl.rate.TensionRateVecEnv: {max_rate: 20.0}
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

UnderactuatedFingerFull-v0: &full
  env_kwargs:
    action_mode: tendon
    reward_weights: {success: 100.0, force: 20.0, position: 20.0}
  vec_env_wrapper:
    - funnelgrasp.rl.rate.ActionRepeatVecEnv: {repeat: 10}
    - funnelgrasp.rl.rate.TensionRateVecEnv: {max_rate: 20.0}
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

# the bare id's task is "full": the same entry
UnderactuatedFinger-v0: *full
