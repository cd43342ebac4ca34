# switching tuned by python -m backlash_controller.tune on reference_car.yaml, true states,
# objective: rise time on tip_in, limits also on - (contact jerk of industrial: tip_in 35.71 m/s^3).
# Result: tip_in: rise 0.336 s, contact jerk 35.7, max jerk 46.6 m/s^3; LIMITS NOT ALL MET.
/**:
  ros__parameters:
    laws:
      switching:
        k1: 17.41613469083538
        k2: 359.76849646246086
        k3: 60.6169341433673
        k4: 333.3599862549033
        landing_offset: 0.030113486286192686
        gap_at_tip: true
