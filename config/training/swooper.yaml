# The paper's two-stage PPO pipeline (Learning-to-fly, then Learning-to-grasp), no
# demonstrations: `swooper-rt train --stage both`. Keys: swooper_rt/training/config.py.
# Reward weights l1, l3..l7 and the crash term are the paper's (FACTS 1); every departure
# below is in docs/training.md ("Departures from the paper") with its measured reason.
seed: 1
n_envs: 128
physics_hz: 240
control_hz: 30
config: hil.yaml
normalize_obs: true
normalize_reward: true
checkpoint_every_steps: 500000
# fixed observation scale (mean 0), needed by the mirror symmetry
obs_scale: [0.5, 0.5, 0.5, 0.3, 0.3, 0.6, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.5, 1.0]
mirror_symmetry: xy
action: {thrust_offset: 9.80665, thrust_scale: 9.80665, rate_scale: [3.0, 3.0, 2.0]}
reward: {l1: 1.0, l2: 0.5, l3: 0.1, l4: 0.4, l5: 10.0, l6: 4.0, l7: 1.0, crash: -10.0,
         alive_bonus: 2.0, grasp_alive_bonus: 0.0, fly_terms_in_grasp: true,
         precision_w: 1.0, precision_sigma_m: 0.1,
         yaw_precision_w: 1.0, yaw_precision_sigma_deg: 20, yaw_precision_ramp: [0.0, 0.0],
         grasp_precision_scale: 0.0, table_contact: -2.0,
         close_within_m: 0.05, hold_w: 1.0, grasp_speed_w: 100.0}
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
  object_min_m: [0.6, -0.8, -0.45]
  object_max_m: [1.3, 0.8, -0.1]
  object_yaw_deg: 60
  near_start_frac: 0.5
  near_start_m: [0.2, 1.0]
  near_start_speed_mps: [0.0, 1.5]   # the swoop's last metre, towards the grasp point
  near_start_up_m: 0.05
  near_start_yaw_deg: 10
  contact_ends_episode: true
  bootstrap_mission_end: true
stage1: {total_steps: 3000000, learning_rate: 0.001, learning_rate_final: 0.0001,
         n_steps: 128, batch_size: 1024, n_epochs: 5, log_std_init: -1.6, log_std_final: -2.3}
stage2: {total_steps: 8000000, learning_rate: 0.0003, n_steps: 128, batch_size: 1024,
         n_epochs: 5, log_std_init: -1.0, gripper_log_std: -1.0}
scratch: {total_steps: 11000000, learning_rate: 0.0003, n_steps: 128, batch_size: 1024,
          n_epochs: 5, log_std_init: -0.5}
