# pid tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on - (contact jerk of industrial: tip_in 35.71 m/s^3).
# Result: tip_in: rise 0.715 s, contact jerk 35.7, max jerk 35.7 m/s^3; all limits met.
/**:
  ros__parameters:
    laws:
      pid:
        kp: 14.455670385286634
        ki: 47.61304129780846
        kd: 0.29581561540284323
        tau_d: 0.02
        anti_windup: 1.0
