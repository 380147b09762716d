# Stable-Baselines3 DQN with MlpPolicy (highway), highway-env's documented recipe as default.
defaults:
  - /schema/learner/dqn@_here_
  - _self_
name: dqn
gamma: 0.8
timesteps: 20000
learning_rate: 5.0e-4
buffer_size: 15000
learning_starts: 200
batch_size: 32
train_freq: 1
target_update_interval: 50
exploration_fraction: 0.7
net_arch: [256, 256]
checkpoint_freq: 2000
eval_episodes: 200
