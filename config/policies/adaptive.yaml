# Thesis eq. 3.19-3.21: I = I_min + (I_max - I_min) / (1 + exp(alpha * (x + beta))),
# x = lambda_P * w_P * dtrPCov + lambda_O * w_O * dtrOCov. Each rate is first divided by the
# running median of its absolute value (rate_normalization), so x counts typical rates and
# lambda = 10 drives typical growth to ~I_min and typical shrink to ~I_max.
# Thesis fidelity (raw rates): -p interval_policy.adaptive.rate_normalization:=none and choose
# lambda_p / lambda_o for your covariance magnitudes. See README, "Interval policies".
/**:
  ros__parameters:
    interval_policy:
      type: adaptive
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
