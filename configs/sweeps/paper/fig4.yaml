# Fig. 4: the density f(x_P, z) on the vertical cross-section, N_u = 3, time-averaged over
# t in [1500, 21500]: (a) lambda = 9, zeta = 0.2; (b) lambda = 9, zeta = 2; (c) lambda = 0.5,
# zeta = 0.2. One sample each (the grid below also runs lambda = 0.5, zeta = 2).
name: fig4
base: ../../paper/nu3_lambda9_zeta0.1.yaml
set:
  integrator.t_end: 21500
  output.trajectory_every: null
  analysis.start: 1500
  analysis.density_every: 1.0
  analysis.msd_every: null
  analysis.swirl_every: null
grid:
  lambda: [9.0, 0.5]
  zeta: [0.2, 2.0]
samples: 1
replicas_per_job: 1
measure: {window: [1500, 21500]}
scales:
  smoke:
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1, analysis.start: 2, analysis.density_every: 0.1,
          analysis.density_bins: 20, analysis.density_x_range: [-5, 5], analysis.density_z_range: [-5, 5]}
    measure: {window: [2, 6]}
  laptop:        # to t = 1500, averaged over [500, 1500] (the paper: [1500, 21500])
    set: {integrator.t_end: 1500, analysis.start: 500}
    measure: {window: [500, 1500]}
