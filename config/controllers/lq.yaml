# lq tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on tip_out, drive (--check-limits own; contact jerk m/s^3 / rise time of industrial: tip_in 35.71, tip_out 23.01 / 0.329 s, drive tip_ins 35.85 / 0.404 s, drive tip_outs 32.28 / 0.358 s).
# Result: tip_in alpha x0.5: rise 0.322 s, contact jerk 30.2, max jerk 30.2 m/s^3; tip_in alpha x2.0: rise 0.310 s, contact jerk 27.9, max jerk 27.9 m/s^3; tip_in: rise 0.257 s, contact jerk 27.7, max jerk 27.7 m/s^3; tip_out: rise 0.220 s, contact jerk 19.9, max jerk 32.6 m/s^3; drive: worst contact jerk tip-in 28.8 / tip-out 20.2 m/s^3; all limits met.
# r_du = 1.0 (fixed during the tuning) and the steady-driving gain (steady_after 0.5 s, r_du_steady 20,
# steady_blend 0.5 s) were set by hand from the request chatter on estimated states (make bench's
# drives): 3.0-7.6 Nm per period with r_du 1.0 alone, 0.9-2.5 Nm with the steady gain; see BENCHMARKS.md.
# landing_offset: 0.042 by hand instead of the tuner's 0.0468 (10 % lower): on estimated states with the
# true alpha at 2x it landed at 1.25-1.40x its nominal contact jerk (drives 0-3), 1.28-1.37x on the
# held-out drives 5-7; with 0.042 at 1.18-1.32x and 1.18-1.24x, rise times 0.61-0.67x industrial's
# (measured after the last change of the law's code; BENCHMARKS.md has the table).
/**:
  ros__parameters:
    laws:
      lq:
        q_int: 4157813.767505966
        q_osc: 35.73009462136774
        q_twist: 1.0
        q_torque: 0.00010000000000000009
        r_u: 0.001145664081293518
        r_du: 1.0
        k5: 16694.929630571256
        k6: 2020.0065517020143
        k7: 79.57446513608657
        landing_offset: 0.042
        landing_offset_out: 0.026012149399112824
        gap_at_tip: true
        contact_lead: 0.010815756563562737
        steady_after: 0.5
        r_du_steady: 20.0
        steady_blend: 0.5
