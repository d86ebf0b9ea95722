# The paper's Fig. 4: its pipeline and its two comparisons, 5 seeds each
# (`swooper-rt train --sweep config/training/fig4.yaml`, docs/training.md "Sweeps (Fig. 4)").
# Keys: swooper_rt/training/sweep.py. `config` is a training config beside this file (or a
# path); `overrides` sets its keys by dotted name, checked like the file's own keys.
seeds: [1, 2, 3, 4, 5]
steps: null          # null: each stage's total_steps from its config; a number: every stage's
twin: {scenarios: table1, trials: 10, seed: 0}   # each seed's final policy, Table I x 10
settings:
  - name: swooper    # the paper's pipeline: Learning-to-fly, then Learning-to-grasp
    stage: both
    config: swooper.yaml
  - name: tfs        # training from scratch: one stage, combined reward and the curriculum
    stage: scratch   # (the object's yaw range widened as missions succeed); the same
    config: swooper.yaml   # 11 M steps as the two stages together
    overrides: {grasp.yaw_curriculum: true}
  - name: no_phase   # the r_phase ablation: stage 2 without phase rewards
    stage: both
    config: swooper.yaml
    overrides: {reward.phase_rewards: false}
