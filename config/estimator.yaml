# Estimator tuning, shared by the nodes (pulse_prefilter, size_estimator,
# state_estimator: parameters prefilter.*, size.*, state.*) and by the offline
# replay (python -m backlash_estimator.replay --params FILE).
# Units: rad, s, Nm. Every key is validated; unknown keys are refused.
# Node parameters of the size_estimator set per graph, not here (this file is
# shared by every estimator node and the replay), with their defaults:
#   state_file: ""       # JSON state file (persisted estimate, restored at start); empty: off
#   state_period: 1.0    # s between state file writes (and one on shutdown)
/**:
  ros__parameters:
    prefilter:
      engine:
        tooth_error_std: 0.0005   # rad, per-tooth flank error of the 60-2 wheel
        q_jerk: 3.0e+5            # rad^2/s^5
      wheel:
        tooth_error_std: 0.0015   # rad, per-tooth flank error of the ABS wheel
        q_jerk: 300.0             # rad^2/s^5
        learn_pattern: true       # learn and remove the flank errors online
        pattern_memory: 30        # revolutions the learnt pattern remembers
    size:
      rate: 100.0            # Hz (the ECS rate)
      q_omega_m: 1.0         # (rad/s)^2/s
      q_omega_l: 0.001       # (rad/s)^2/s
      q_t_l: 100.0           # Nm^2/s, road-load random walk
      q_t_m: 10.0            # Nm^2/s
      q_theta_o: 2.0e-6      # rad^2/s, offset random walk (convergence speed vs noise)
      r_theta_m: 5.0e-8      # rad^2 (prefilter error, engine)
      r_theta_l: 1.0e-6      # rad^2 (prefilter error, wheel)
      u_zero: 0.0            # Nm, request separating the sides
      u_margin: 8.0          # Nm, |u - u_zero| that holds a contact
      min_wait: 0.3          # s after a sign change of u(t - L_e)
      settle_time: 0.05      # s
      settle_rate: 0.15      # rad/s, |omega_m/i - omega_l| when settled
      alpha_filter_tau: 2.0  # s, low-pass of alpha_hat (Paper V Fig. 6)
      alpha_min: 0.0         # rad
    state:
      rate: 1000.0           # Hz
      q_omega_m: 10.0
      q_omega_l: 0.01
      q_t_l: 1000.0
      q_t_m: 1000.0
      r_theta_m: 5.0e-8
      r_theta_l: 1.0e-6
      release_hysteresis: 0.0
