# Speed sweep: fly with `swooper-rt eval --scenarios speed_sweep --swoop-speeds 0.6,0.8,...`;
# the classical pilot's swoop speed is the swept variable, these are the geometries it is swept on.
scenarios: [table1_a.yaml, table1_d.yaml]
