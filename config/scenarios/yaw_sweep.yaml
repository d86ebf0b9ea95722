# Success vs relative object yaw, -90..90 deg in 15 deg steps (Table I case A geometry).
scenarios: [yaw_m90.yaml, yaw_m75.yaml, yaw_m60.yaml, yaw_m45.yaml, yaw_m30.yaml,
            yaw_m15.yaml, yaw_p0.yaml, yaw_p15.yaml, yaw_p30.yaml, yaw_p45.yaml,
            yaw_p60.yaml, yaw_p75.yaml, yaw_p90.yaml]
