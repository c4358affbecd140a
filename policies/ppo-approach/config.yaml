env_id: UnderactuatedFinger-v0
env_kwargs:
  task: approach
  action_mode: tendon
  reward_weights:
    success: 100.0
    force: 20.0
    position: 20.0
n_envs: 16
policy: MlpPolicy
normalize:
  norm_obs: true
  norm_reward: true
tension_rate: 20.0
action_repeat: 10
hyperparams:
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -1.0
timesteps: 1000000
run:
  algo: ppo
  task: approach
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
