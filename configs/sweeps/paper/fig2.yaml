# Fig. 2: p_m, the fraction of rotating clusters among the samples that stayed one
# cluster, vs zeta at N_u = 1, 2, 3, lambda = 9; 100 samples per point, t = 3000,
# rotating = mean M > mean P over [2500, 3000]. (a) zeta in [0, 0.2], (b) zeta in [0, 2].
name: fig2
base: ../../paper/nu1_lambda9_zeta0.1.yaml
set:
  output.trajectory_every: null
  analysis.msd_every: null
  analysis.density_every: null
  analysis.swirl_every: null
grid:
  N_u: [1, 2, 3]
  zeta: [0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.5, 1.0, 1.5, 2.0]
samples: 100
replicas_per_job: 8
measure: {window: [2500, 3000]}
scales:
  smoke:
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1}
    grid: {N_u: [1, 3], zeta: [0.1, 2.0]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [3, 6]}
  laptop:         # N = 3000 to t = 500, 4 samples at 4 zeta, N_u = 1 and 3; window [400, 500]
    set: {integrator.t_end: 500}
    grid: {N_u: [1, 3], zeta: [0.0, 0.1, 0.5, 2.0]}
    samples: 4
    replicas_per_job: 4
    measure: {window: [400, 500]}
