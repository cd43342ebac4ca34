# Parameters of the `arbiter` node (backlash_controller.arbiter.ArbiterParams);
# the laws' tuned parameters come from config/controllers/ (params_file).
# These are the in-vehicle (real-time) settings: the node's own clock, a
# deadline of half a period per tick. The lockstep graph
# (graphs/sim_closed_loop.yaml) sets use_sim_time and a long input_timeout.
/**:
  ros__parameters:
    controller: lq              # industrial pid pid_comp switching switching_mod lq
    rate: 100.0                 # Hz, must match the plant's control_period
    inputs: estimated           # estimated | truth
    a_released: -1.0            # m/s^2 at released pedal
    a_full: 3.0                 # m/s^2 at full pedal
    tip_hysteresis: 2.0         # Nm
    mode_hysteresis: 0.002      # rad
    min_dwell: 0.02             # s
    max_gap_time: 0.6           # s in the gap mode with no contact on the demanded side
    max_gap_attempts: 2         # gap-mode entries per manoeuvre
    stale_after: 0.015          # s: a state estimate older at the tick is gone (1.5 periods)
    size_timeout: 0.015         # s: the same for the size estimate
    pedal_timeout: 0.1          # s: an older pedal is taken as released
    stamp_tolerance: 0.5        # s an input stamp may lie ahead of the node's clock
    recover_time: 0.2           # s
    min_traverses: 3            # traverses seen by the size estimator before a switching law runs
    alpha_band: 4.0             # a size estimate beyond the vehicle file alpha x/÷ 4 is implausible: fallback
    switch_rate: 10000.0        # Nm/s: the largest step at a switch is switch_rate / rate
    bumpless_time: 0.3          # s
    max_input_lag: 0.002        # s
    input_timeout: 0.005        # wall s after a tick arrived: run with what is there
    timing_log: ""              # folder for arbiter_timing.npz; empty: none
