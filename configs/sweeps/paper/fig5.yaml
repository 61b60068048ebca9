# Fig. 5: the vertical MSD Delta_z; gamma and D_z vs zeta (fit Delta_z = 2 D_z dt^gamma on
# dt in [5, 50]), N_u = 1, lambda = 7 and 9, origins t0 >= 2500.
name: fig5
base: ../../paper/nu1_lambda9_zeta0.1.yaml   # analysis.msd_every = 0.05 from t = 2500
set:
  output.trajectory_every: null
  analysis.density_every: null
  analysis.swirl_every: null
grid:
  lambda: [7.0, 9.0]
  zeta: [0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0]
samples: 10
replicas_per_job: 5
measure: {window: [2500, 3000], fit_range: [5, 50]}
scales:
  smoke:
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1, analysis.start: 1, analysis.msd_every: 0.05}
    grid: {lambda: [9.0], zeta: [0.1, 2.0]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [3, 6], fit_range: [0.1, 2]}
  laptop:
    set: {integrator.t_end: 500, analysis.start: 400}
    grid: {lambda: [9.0], zeta: [0.0, 0.1, 0.5, 2.0]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [400, 500], fit_range: [5, 50]}
