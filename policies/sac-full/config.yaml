env_id: UnderactuatedFinger-v0
env_kwargs:
  task: full
  action_mode: tendon
  reward_weights:
    success: 100.0
    force: 20.0
    position: 20.0
n_envs: 16
policy: MlpPolicy
normalize:
  norm_obs: true
  norm_reward: false
tension_rate: 20.0
action_repeat: 10
hyperparams:
  learning_starts: 10000
  buffer_size: 1000000
  batch_size: 256
  train_freq: 1
  gradient_steps: 2
  gamma: 0.99
  learning_rate: 0.0003
  policy_kwargs:
    net_arch:
    - 64
    - 64
    use_sde: false
timesteps: 1000000
run:
  algo: sac
  task: full
  timesteps: null
  seed: 0
  n_envs: null
  eval_freq: 25000
  eval_episodes: 32
  checkpoints: 0
  tensorboard: null
  progress: false
  hyperparams: {}
sensors: envs.observation.default_noise(1.0)
actions: tension rate in [-1, 1] x 20.0 N/s
