# Thesis baseline: a fixed 0.1 s mapping interval (LIO-SAM's mappingProcessInterval).
/**:
  ros__parameters:
    mappingProcessInterval: 0.1
    interval_policy:
      type: static
