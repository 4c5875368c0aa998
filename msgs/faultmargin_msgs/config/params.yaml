# Parameters of `faultmargin node` (the rcl params-file form). Every key of configs/node.toml is
# a parameter under its dotted name; `ros2 param describe` says which can change while running.
/**:
  ros__parameters:
    advisor:
      decision_period_s: 1.0
      horizon_s: 600.0
      tolerance_pa: 10.0
    timing:
      staleness_s: 2.0
      forecast_deadline_s: 1.0
