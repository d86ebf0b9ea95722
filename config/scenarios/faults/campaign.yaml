# Fault-injection campaign (docs/reliability.md): every fault the failsafe ladder claims to handle,
# injected into Table I case A. Keys of a fault: docs/evaluation.md and swooper_rt/evaluation/faults.py.
# `phases` / `durations_s` expand one entry into one case per value (null = permanent).
# End states: finished, landed, descended, disarmed, grounded, airborne, crashed.
name: campaign
scenario: table1_a
trials: 20
faults:
  # mocap dropouts (whole mocap system): 0.1 s is below mocap_timeout_s + mocap_lost_s, so the
  # mission goes on (rides out: a missed grasp and the autopilot's landing, the ladder at
  # NOMINAL throughout, is the mission's own outcome); 0.5 s and permanent exceed
  # safety.mocap_lost_s (0.3 s): blind descent, which hands over to a controlled landing when
  # mocap comes back (0.5 s). A fault after the object was carried (TERMINAL, LAND) still counts
  # as finished when the drone comes down safely; a loss 0.2 s into TAKEOFF may find the drone
  # still on the ground, and staying there (grounded) is the safe end.
  - kind: mocap_dropout
    durations_s: [0.1]
    phases: [TAKEOFF, HOVER, APPROACH, GRASP, LIFT, TERMINAL, LAND]
    delay_s: 0.2
    expected: [finished]
    rides_out: true
  - kind: mocap_dropout
    durations_s: [0.5]
    phases: [TAKEOFF]
    delay_s: 0.2
    expected: [landed, descended, finished, grounded]
  - kind: mocap_dropout
    durations_s: [0.5]
    phases: [HOVER, APPROACH, GRASP, LIFT, TERMINAL, LAND]
    delay_s: 0.2
    expected: [landed, descended, finished]
  - kind: mocap_dropout
    durations_s: [null]
    phases: [TAKEOFF]
    delay_s: 0.2
    expected: [descended, finished, grounded]
  - kind: mocap_dropout
    durations_s: [null]
    phases: [HOVER, APPROACH, GRASP, LIFT, TERMINAL, LAND]
    delay_s: 0.2
    expected: [descended, finished]
  - name: imu_stall_0.5s_APPROACH
    kind: imu_stall
    phase: APPROACH
    delay_s: 0.3
    duration_s: 0.5
    expected: [landed]
  - name: imu_stall_perm_HOVER
    kind: imu_stall
    phase: HOVER
    delay_s: 0.5
    expected: [landed]
  - name: fc_link_loss_perm_HOVER
    kind: fc_link_loss
    phase: HOVER
    delay_s: 0.5
    expected: [landed]
  - name: fc_link_loss_perm_LIFT
    kind: fc_link_loss
    phase: LIFT
    delay_s: 0.2
    expected: [landed, finished]   # a LAND after the object reached the terminal point finishes
  - name: nan_action_APPROACH
    kind: nan_action
    phase: APPROACH
    delay_s: 0.3
    expected: [landed]
  - name: nan_observation_APPROACH
    kind: nan_observation
    phase: APPROACH
    delay_s: 0.3
    expected: [landed]
    expected_classical: [finished]   # the classical pilot does not read the observation
    rides_out: true
  - name: geofence_breach_HOVER
    kind: geofence_shrink
    phase: HOVER
    delay_s: 0.5
    expected: [landed]
  - name: geofence_breach_LIFT
    kind: geofence_shrink
    phase: LIFT
    delay_s: 0.3
    expected: [landed, finished]
  - name: kill_HOVER
    kind: kill
    phase: HOVER
    delay_s: 0.5
    expected: [disarmed]
  - name: kill_APPROACH
    kind: kill
    phase: APPROACH
    delay_s: 0.5
    expected: [disarmed]
  - name: object_missing
    kind: mocap_dropout
    body: object
    phase: START
    expected: [landed]
  - name: object_knocked_over_APPROACH
    kind: object_knocked_over
    phase: APPROACH
    delay_s: 0.2
    expected: [landed]
  - name: servo_stuck_open
    kind: servo_stuck_open
    phase: START
    expected: [landed]
  - name: overrun_burst_0.2s_HOVER
    kind: overrun_burst
    phase: HOVER
    delay_s: 0.5
    duration_s: 0.2
    expected: [finished]
    rides_out: true
  - name: overrun_burst_2s_APPROACH
    kind: overrun_burst
    phase: APPROACH
    delay_s: 0.2
    duration_s: 2.0
    expected: [landed]
