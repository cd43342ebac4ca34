# lq for the reference car: the geometric mean (in log space, weight 0.5) of two runs of
# python -m backlash_controller.tune --controller lq --gap-at-tip true --alpha-checks 0.5,2 (true states,
# tip-in objective, tip-out checked): --alpha-ratio 1.2 gave 0.283 s / 25.2 m/s^3, --alpha-ratio 1.1 gave
# 0.286 s / 26.2 m/s^3 (true states). The blend was chosen on estimated states (make bench's drive, seed 0):
# 0.285 s / 26.4 m/s^3; alpha 0.5x 20.1, 2x 31.8 m/s^3. Other drives: see BENCHMARKS.md.
/**:
  ros__parameters:
    laws:
      lq:
        q_int: 1012948.8303295261
        q_osc: 33.90902524389892
        q_twist: 1.0
        q_torque: 0.00010000000000000009
        r_u: 0.0006219948330381927
        k5: 16241.027315723417
        k6: 1747.034793538746
        k7: 75.58006497329099
        landing_offset: 0.033768313432289386
        gap_at_tip: true
