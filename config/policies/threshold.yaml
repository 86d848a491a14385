# Thesis eq. 4.2 in the meaning of its figures 4.4-4.5: 2.0 s while the pose covariance
# shrinks (known places), 0.1 s while it grows. See README, "Interval policies".
/**:
  ros__parameters:
    interval_policy:
      type: threshold
      threshold:
        short_interval: 0.1
        long_interval: 2.0
        p1: 0.0
        p2: 0.0
        combine: "or"
