# A small fault campaign for quick checks: one fault of each main family.
name: smoke
scenario: table1_a
trials: 2
faults:
  - {kind: mocap_dropout, phase: HOVER, delay_s: 0.5, duration_s: null, expected: [descended]}
  - {name: kill_HOVER, kind: kill, phase: HOVER, delay_s: 0.5, expected: [disarmed]}
  - {name: servo_stuck_open, kind: servo_stuck_open, phase: START, expected: [landed]}
