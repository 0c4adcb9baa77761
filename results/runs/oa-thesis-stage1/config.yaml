preset: thesis
controller: oa
stages:
- 1
steps: 40000
seed: 0
num_envs: 1
eval_episodes: 100
checkpoint_steps: 10000
keep_buffer: false
lidar_profile: os1-64
steps_per_stage: {}
algo:
  name: ddpg
  learning_rate: 1.0e-05
  batch_size: 32
  gamma: 0.99
  tau: 0.001
  buffer_size: 1000000
  learning_starts: 100
  action_noise_std: 0.1
  net_arch:
  - 64
  - 64
  n_steps: 1
  policy_delay: 1
  target_policy_noise: 0.0
  expert_weight: 0.0
  q_weight: 0.0
expert:
  demo_steps: 0
  demo_noise_std: 0.3
  bc_epochs: 0
  critic_warmup_updates: 0
reward_scale:
  dense: 1.0
  goal: 1.0
  collision: 1.0
resolved:
  stage 1:
    steps: 40000
    epochs: 20.0
    thesis_epochs: 750
    delta_max_m: 4.0
    episode_s: 30.0
    decision_hz: 10
    reward:
      q:
      - 0.7
      - 0.7
      - 1.1
      - 0.03
      - 0.03
      - 0.05
      r:
      - 0.001
      - 0.001
      - 0.0009
      r_goal: 10.0
      r_collision: 10.0
      sigma_stack:
      - 0.15
      - 0.2
      - 0.15
      delta_r_m: 0.25
      delta_v_mps: 0.3
      r_outside: 0.0
      sigma_te: 5.0
      delta_track_m: 1.0
      tracking_weight: 0.0
      dense_scale: 1.0
