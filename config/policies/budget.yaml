# Mapping compute capped at a share of one core, around the adaptive policy:
# interval = max(adaptive interval, mean CPU s per cycle over the last `window` cycles / cpu_share).
/**:
  ros__parameters:
    interval_policy:
      type: budget
      budget:
        wrapped: adaptive
        cpu_share: 0.3
        window: 20
      adaptive:
        min_interval: 0.1
        max_interval: 2.0
        alpha: 0.4
        beta: 2.0
        lambda_p: 10.0
        lambda_o: 10.0
        w_p: 0.5
        w_o: 0.5
        rate_normalization: running_scale
        normalization_window: 50
        normalization_floor: 1.0e-12
