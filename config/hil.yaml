# swooper-rt --hil: the same daemon against the embedded pybullet twin.
base: drone.yaml
control:
  controller: policy
drivers:
  mocap:
    kind: plant
    endpoint: tcp://127.0.0.1:5560
  fc:
    kind: plant
    port: ""
    acc_1g_lsb: 256
  gripper:
    kind: plant
    pin_factory: mock
safety:
  min_battery_v: 0.0
ote:
  hover_throttle: 0.32   # the twin airframe's (hil/airframe.py hover throttle)
realtime:
  lock_memory: false  # a laptop's HIL run maps torch and pybullet: not worth pinning in RAM
ground:
  enabled: false
  command_bind: tcp://127.0.0.1:5570
  status_bind: tcp://127.0.0.1:5571
  server_secret_key: ""
  authorized_keys: []
hil:
  airframe: airframe/swooper.yaml
  mocap_noise_m: 0.0005
