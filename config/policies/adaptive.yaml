# Thesis eq. 3.19-3.21: I = I_min + (I_max - I_min) / (1 + exp(alpha * (x + beta))),
# x = lambda_P * w_P * dtrPCov + lambda_O * w_O * dtrOCov. See README, "Interval policies".
/**:
  ros__parameters:
    interval_policy:
      type: adaptive
      adaptive:
        min_interval: 0.1
        max_interval: 2.0
        alpha: 0.4
        beta: 2.0
        lambda_p: 1.0
        lambda_o: 1.0
        w_p: 0.5
        w_o: 0.5
        rate_normalization: running_scale
        normalization_window: 50
