# Fig. 1 of Ito & Uchida (gravity): snapshots at t = 3000, one sample per panel
# (a-d: N_u = 1, e-h: N_u = 3; lambda = 9; zeta = 0.1, 0.2, 0.5, 2.0; sphere start).
#   taichi-school reproduce fig1 [--scale smoke|laptop]
name: fig1
base: ../../paper/nu1_lambda9_zeta0.1.yaml   # N = 3000, box 40x40x50, sphere of radius 8, t_end 3000
set:
  output.trajectory_every: 100
  analysis.msd_every: null
  analysis.density_every: null
  analysis.swirl_every: null
grid:
  N_u: [1, 3]
  zeta: [0.1, 0.2, 0.5, 2.0]
samples: 1
replicas_per_job: 1
measure: {window: [2500, 3000]}
scales:
  smoke:          # the pipeline in a minute on 2 cores: 60 agents for t = 6 (not the physics)
    set: {model.N: 60, box.L: [10, 10, 12], initial.radius: 2.5, integrator.t_end: 6,
          output.observe_every: 0.1, output.trajectory_every: 2}
    grid: {zeta: [0.1, 2.0]}
    measure: {window: [3, 6]}
  laptop:         # N = 3000 to t = 600 (the paper: 3000), window moved to [500, 600]
    set: {integrator.t_end: 600}
    measure: {window: [500, 600]}
