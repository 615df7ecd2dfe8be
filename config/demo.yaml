# The default scenario: the paper's planar case alpha = 1, tau = 0.1, history iota+,
# from a point outside the undelayed basin (|z0| = 0.55 > alpha/2) that the delay
# brings inside (c(1, 0.1) = 0.6396). Works as `--ros-args --params-file` too.
/**:
  ros__parameters:
    use_sim_time: true
    alpha: 1.0
plant:
  ros__parameters:
    system: planar
    initial_state: [1.0, 0.0, 0.55]
    step: 0.001
    duration: 20.0
delay_relay:
  ros__parameters:
    delay: 0.1
    max_delay: 1.0
    history: iota+
controller:
  ros__parameters:
    order: consistent
monitor:
  ros__parameters:
    record_every: 10
