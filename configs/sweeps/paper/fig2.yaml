# Figs. 2 and 3 of Ito & Uchida (gravity), measured on the same runs (the paper's Fig. 3
# is the same ensemble as Fig. 2's N_u = 1 and 3): lambda = 9, 100 samples per point,
# t = 3000, window [2500, 3000].
#   Fig. 2: p_m, the fraction of rotating clusters (mean M > mean P over the window) among
#     the samples that stayed one cluster, vs zeta at N_u = 1, 2, 3.
#   Fig. 3: P, M, R_o, S_1, S_2, S_3 vs zeta at N_u = 1 and 3, with the cylinder
#     predictions M = Psi(S_3/R_o) and M = w Psi(S_3/R_o) (w: analysis.swirl_every).
#   taichi-school reproduce fig2|fig3 [--scale smoke|laptop]   (either draws from these runs)
name: fig2
base: ../../paper/nu1_lambda9_zeta0.1.yaml   # analysis.swirl_every = 1 from the base (w)
set:
  output.trajectory_every: null
  analysis.msd_every: null
  analysis.density_every: null
grid:
  N_u: [1, 2, 3]
  zeta: [0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.5, 1.0, 1.5, 2.0]
samples: 100
replicas_per_job: 8
measure: {window: [2500, 3000]}
scales:
  smoke:
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1, analysis.start: 0, analysis.swirl_every: 0.5}
    grid: {N_u: [1, 3], zeta: [0.1, 2.0]}
    samples: 2
    replicas_per_job: 2
    measure: {window: [3, 6]}
  laptop:         # N = 3000 to t = 400, 4 samples at 4 zeta, N_u = 1 and 3; window [300, 400]
    set: {integrator.t_end: 400, analysis.start: 300}
    grid: {N_u: [1, 3], zeta: [0.0, 0.1, 0.5, 2.0]}
    samples: 4
    replicas_per_job: 4
    measure: {window: [300, 400]}
