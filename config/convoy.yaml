# Convoy parameters, one file for every node:
#   --ros-args --params-file config/convoy.yaml
# Gains are the paper's Table 1 (Hirata-Acosta et al. 2021); docs/nodes.md says what each
# one does. Units SI, radians.
/**:
  ros__parameters:
    robots: [khepera0, khepera1, khepera2]   # mocap rigid-body names; robots[0] leads
    control_period: 0.02                     # s, the paper's 20 ms sample time
    world_frame: world
    trajectory: circle                       # circle | lemniscate | waypoints
    # attitude observer (8)
    k_a: 3.0
    # position loop (22a)/(24a): K_eta = k_eta I, K_beta = k_beta I
    k_eta: 4.0
    k_beta: 3.5
    # attitude loop (22b)/(24b). Not in the paper's Table 1: our choice, same as k_a.
    k_o: 3.0
    lambda_c: 10.0                           # rad/s, dirty-derivative cutoff (lambda is a Python keyword)
    # velocity observer (28): kappa I, zeta I
    kappa: 20.0
    zeta: 5.0
    # state-dependent delay (19). a = 3 for the circle, 5 for the lemniscate.
    delay_a: 3.0
    delay_b: 1.0
    delay_gamma: 1.0
    delay_s0: 0.0                            # s_j(0)
    delay_form: chain                        # chain (tau_j = tau_{j-1} + s_j) | paper (tau_j = s_j + s_{j-1})
