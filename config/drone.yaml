# swooper-rt on the drone (Raspberry Pi 4B + Betaflight F722 over UART).
# Every key is documented in swooper_rt/config.py; SI units throughout.
control:
  rate_hz: 30
  # The bundled learned policy (swooper-v5: cloned from the classical pilot, fine-tuned
  # with PPO; docs/training.md) flies the grasp: 98/100 Table I missions in the HIL twin at
  # 1.36 m/s. `controller: classical` flies the trajectory controller instead (93/100 at
  # 1.28 m/s). Nothing has flown on hardware yet.
  controller: policy
  policy_file: bundled

drivers:
  mocap:
    kind: zmq
    endpoint: tcp://192.0.2.10:5560   # the ground relay; edit for your lab
    drone_body: drone
    object_body: object
    latency_s: 0.005
  fc:
    kind: msp
    port: /dev/serial0
    baudrate: 115200
    receiver: msp
    rc_rate_hz: 50
    imu_rate_hz: 150
    channel_map: AETR
    arm_channel: 4
    acc_1g_lsb: 2048
  gripper:
    kind: gpiozero
    pin: 18
    pin_factory: pigpio
    closed_pulse_s: 0.0010
    open_pulse_s: 0.0020
    close_time_s: 0.1
    failsafe: hold

estimation:
  position_noise_m: 0.0005    # Vicon-class mocap; raise for noisier systems

rates:
  rates_type: ACTUAL
  rc_rate: [7, 7, 7]
  expo: [0, 0, 0]
  super_rate: [67, 67, 67]

mission:
  hover_height_m: 1.0
  grasp_offset_m: [0.0, 0.0, 0.16]
  d_dist_m: 0.1
  d_yaw_deg: 15
  d_obj_m: 0.25
  terminal_offset_m: [0.8, 0.0, 0.3]

safety:
  geofence:
    min: [-3.0, -3.0, -0.1]
    max: [3.0, 3.0, 2.5]
  max_tilt_deg: 60
  max_speed_mps: 4.0
  min_battery_v: 13.2

ote:
  hover_throttle: 0.30

realtime:
  # While the daemon runs (the unit also gives it SCHED_FIFO 50 on cores 2-3):
  cpu_latency_us: 0   # PM QoS: no deep idle state between ticks (udev rule, docs/operations.md)
  lock_memory: true   # mlockall: nothing swapped to the SD card (LimitMEMLOCK=infinity)

fallback:
  kp_pos: [4.0, 4.0, 10.0]   # z stiffer than xy: the swoop must hold the grasp height
  kd_vel: [3.0, 3.0, 5.0]
  ki_pos_z: 3.0

ground:
  enabled: true
  command_bind: tcp://0.0.0.0:5570
  status_bind: tcp://0.0.0.0:5571
  server_secret_key: /etc/swooper-rt/keys/drone.key_secret
  authorized_keys: [/etc/swooper-rt/keys/ground.key]
