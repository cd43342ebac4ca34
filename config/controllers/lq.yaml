# lq tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on tip_out (contact jerk of industrial: tip_in 32.14, tip_out 32.14 m/s^3).
# Result: tip_in alpha x0.5: rise 0.436 s, contact jerk 20.8, max jerk 53.4 m/s^3; tip_in alpha x2.0: rise 0.335 s, contact jerk 25.0, max jerk 25.0 m/s^3; tip_in: rise 0.252 s, contact jerk 31.8, max jerk 31.8 m/s^3; tip_out: rise 0.408 s, contact jerk 21.5, max jerk 21.5 m/s^3.
/**:
  ros__parameters:
    laws:
      lq:
        q_int: 38788.938279028254
        q_osc: 97.11935176523686
        q_twist: 1.0
        q_torque: 0.0001
        r_u: 0.0003345043594841763
        k5: 820.7837947490367
        k6: 803.818366908495
        k7: 256.423109057905
        landing_offset: 0.008547092926256635
        gap_at_tip: false
