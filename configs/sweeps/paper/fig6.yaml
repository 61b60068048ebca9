# Fig. 6: the vortex axis: Theta_z(t) examples and the long-time mean of |Theta_z| vs zeta
# (zeta down to 1e-4), N_u = 1 and 3, lambda = 7, 10 samples, runs to t = 21500; the dashed
# line is Theta_0 = 1/2 - 1/pi (an axis uniformly distributed on the sphere).
name: fig6
base: ../../paper/nu1_lambda9_zeta0.1.yaml
set:
  model.lambda: 7.0
  integrator.t_end: 21500
  output.trajectory_every: null
  analysis.msd_every: null
  analysis.density_every: null
  analysis.swirl_every: null
grid:
  N_u: [1, 3]
  zeta: [0.0001, 0.001, 0.01, 0.1, 1.0]
samples: 10
replicas_per_job: 5
measure: {window: [1500, 21500]}
scales:
  smoke:
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1}
    grid: {N_u: [1], zeta: [0.001, 1.0]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [2, 6]}
  laptop:        # a meaningful subset: N = 3000 to t = 800 (the paper: 21500), N_u = 1, 2 samples at 4 zeta
    set: {integrator.t_end: 800}
    grid: {N_u: [1], zeta: [0.0001, 0.001, 0.01, 0.1]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [300, 800]}
