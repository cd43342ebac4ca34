# Thresholds of the replay's quality gates (python -m backlash_estimator.replay
# --quality FILE). Beyond a *_degraded value the verdict is at least
# "degraded", beyond a *_invalid value "invalid" (exit code 3). What each gate
# compares: README "When the estimate is not valid" and
# backlash_estimator/quality.py. The figures on good data are measured on
# simulated drives and on ../shared/data/external_drive_a (BENCHMARKS.md).
quality:
  edge_share_degraded: 0.01   # rejected + re-inserted edges / edges, per sensor (-)
  edge_share_invalid: 0.05    # (-); 10 % spurious wheel edges: 11 %
  gap_resync_invalid: 0.02    # engine re-synchronisations per gap (-); good data: 0
  ratio_error_invalid: 0.03   # |median(omega_m/omega_l) / i - 1| (-); good data: < 0.5 %
  ratio_min_speed: 1.0        # rad/s, wheel speed above which the ratio is taken
  speed_gain_degraded: 0.05   # |ECS engine_speed / pulse speed - 1| (-)
  min_traverses: 3            # fewer traverses: degraded; none: invalid (no estimate)
  nis_degraded: 3.0           # innovations / expected (1 = as modelled); good data: 0.03-0.5
  nis_invalid: 30.0           # (-)
  overlap_degraded: 0.9       # common window of the logs / longest span (-)
  overlap_invalid: 0.1        # (-); no common window at all is bad input (exit 2)
  min_common_s: 10.0          # s, a shorter common window (a short drive): degraded
  spread_degraded: 0.15       # std of the per-traverse estimates / alpha_hat (-)
  spread_invalid: 0.5         # (-)
