# pid_comp tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on - (contact jerk of industrial: tip_in 35.71 m/s^3).
# Result: tip_in: rise 0.705 s, contact jerk 35.3, max jerk 35.3 m/s^3; all limits met.
/**:
  ros__parameters:
    laws:
      pid_comp:
        kp: 7.875510012312427
        ki: 49.09755734747644
        kd: 0.667090183220894
        tau_d: 0.02
        anti_windup: 1.0
        K: 0.6939218805505565
        tau_filt: 0.09955268722955476
