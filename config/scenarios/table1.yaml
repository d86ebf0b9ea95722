# The five real-flight cases of the paper's Table I.
scenarios: [table1_a.yaml, table1_b.yaml, table1_c.yaml, table1_d.yaml, table1_e.yaml]
