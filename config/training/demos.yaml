# Training config of the demonstration recipe (swooper-rt train --stage demos, docs/training.md):
# the bundled policy's (swooper-v5; swooper-v5-fast with --steps 6000000). A frozen copy of
# the PPO config as it was when the recipe was first run, so that tuning
# config/training/swooper.yaml does not change what reproduces the bundled file; swooper-v4
# was built from this file without the two grasp_speed keys (commit 5c2d7d4).
# The recipe uses: n_envs, control_hz, action, randomization, grasp, reward (PPO fine-tune)
# and stage2 (its PPO hyper-parameters); keys: swooper_rt/training/config.py.
seed: 0
n_envs: 128
physics_hz: 240
control_hz: 30
config: hil.yaml
normalize_obs: true
normalize_reward: true
checkpoint_every_steps: 2000000
action: {thrust_offset: 9.80665, thrust_scale: 9.80665, rate_scale: [3.0, 3.0, 2.0]}
reward: {l1: 1.0, l2: 0.5, l3: 0.1, l4: 0.4, l5: 10.0, l6: 4.0, l7: 5.0, crash: -10.0,
         alive_bonus: 2.0, grasp_alive_bonus: 0.5, fly_terms_in_grasp: true,
         grasp_speed_w: 300.0, grasp_speed_cap_mps: 1.5}
randomization:
  enabled: true
  mass_frac: 0.2
  thrust_gain_frac: 0.15
  latency_s: [0.0, 0.04]
  jitter_s: 0.005
  mocap_noise_m: 0.001
  velocity_noise_mps: 0.02
  attitude_noise_rad: 0.003
  gyro_noise_radps: 0.01
  mocap_delay_s: [0.0, 0.02]
  ote_gain_error_frac: 0.05
curriculum: {start_deg: 0, step_deg: 15, max_deg: 90, window: 512, threshold: 0.5,
             track_s: 1.0, track_fraction: 0.5}
fly:
  episode_s: 5.0
  target_min_m: [-0.6, -1.0, -0.6]
  target_max_m: [1.6, 1.0, 0.5]
grasp:
  episode_s: 12.0
  objects: [foam_block]
  object_min_m: [0.6, -0.8, -0.45]
  object_max_m: [1.3, 0.8, -0.1]
  object_yaw_deg: 60
  near_start_frac: 0.3
  near_start_m: [0.1, 0.4]
  near_start_up_m: 0.05
  near_start_yaw_deg: 10
stage1: {total_steps: 6000000, learning_rate: 0.001, n_steps: 128, batch_size: 1024,
         n_epochs: 5, log_std_init: -1.6}
stage2: {total_steps: 6000000, learning_rate: 0.0003, n_steps: 128, batch_size: 1024,
         n_epochs: 5, log_std_init: -1.0}
scratch: {total_steps: 20000000, learning_rate: 0.0003, n_steps: 128, batch_size: 1024,
          n_epochs: 5, log_std_init: -0.5}
