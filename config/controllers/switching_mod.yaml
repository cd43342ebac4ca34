# switching_mod tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on tip_out (contact jerk of industrial: tip_in 35.71, tip_out 35.71 m/s^3).
# Result: tip_in: rise 0.382 s, contact jerk 28.1, max jerk 28.1 m/s^3; tip_out: rise 0.672 s, contact jerk 9.2, max jerk 13.1 m/s^3; all limits met.
/**:
  ros__parameters:
    laws:
      switching_mod:
        kp: 27.029753288326337
        ki: 117.3131304929454
        kd: 0.4865516953005202
        tau_d: 0.02
        anti_windup: 1.0
        K: 0.4736603150086214
        tau_filt: 0.05
        k5: 575.3229059976914
        k6: 176.02824407652525
        k7: 63.313425098666876
        landing_offset: 0.007156260665678791
        gap_at_tip: false
