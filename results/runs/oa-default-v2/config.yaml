preset: default
controller: oa
stages:
- 1
- 2
- 3
- 4
steps: null
seed: 0
num_envs: 1
eval_episodes: 100
checkpoint_steps: 10000
keep_buffer: true
lidar_profile: os1-64
steps_per_stage:
  1: 20000
  2: 30000
  3: 30000
  4: 30000
algo:
  name: td3
  learning_rate: 0.001
  batch_size: 256
  gamma: 0.98
  tau: 0.005
  buffer_size: 300000
  learning_starts: 1000
  action_noise_std: 0.1
  net_arch:
  - 128
  - 128
  n_steps: 1
  policy_delay: 2
  target_policy_noise: 0.2
  expert_weight: 1.0
  q_weight: 0.25
expert:
  demo_steps: 10000
  demo_noise_std: 0.3
  bc_epochs: 30
  critic_warmup_updates: 2000
reward_scale:
  dense: 0.1
  goal: 1.0
  collision: 10.0
resolved:
  stage 1:
    steps: 20000
    epochs: 10.0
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
      r_collision: 100.0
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
      dense_scale: 0.1
  stage 2:
    steps: 30000
    epochs: 15.0
    thesis_epochs: 500
    delta_max_m: 5.0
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
      r_goal: 20.0
      r_collision: 200.0
      sigma_stack:
      - 0.16
      - 0.21
      - 0.16
      delta_r_m: 0.3
      delta_v_mps: 0.3
      r_outside: 0.0
      sigma_te: 5.0
      delta_track_m: 1.0
      tracking_weight: 0.0
      dense_scale: 0.1
  stage 3:
    steps: 30000
    epochs: 15.0
    thesis_epochs: 500
    delta_max_m: 6.0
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
      r_goal: 30.0
      r_collision: 300.0
      sigma_stack:
      - 0.17
      - 0.22
      - 0.17
      delta_r_m: 0.3
      delta_v_mps: 0.3
      r_outside: 0.0
      sigma_te: 5.0
      delta_track_m: 1.0
      tracking_weight: 0.0
      dense_scale: 0.1
  stage 4:
    steps: 30000
    epochs: 15.0
    thesis_epochs: 500
    delta_max_m: 6.0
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
      r_goal: 30.0
      r_collision: 300.0
      sigma_stack:
      - 0.18
      - 0.22
      - 0.18
      delta_r_m: 0.35
      delta_v_mps: 0.3
      r_outside: 0.0
      sigma_te: 5.0
      delta_track_m: 1.0
      tracking_weight: 0.0
      dense_scale: 0.1
