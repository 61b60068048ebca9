# A tiny demo sweep: 2 x 2 state points x 2 samples, a few minutes on 2 cores.
#   taichi-school sweep configs/sweeps/demo.yaml --jobs 2
#   taichi-school status renders/sweeps/demo
#   taichi-school analyze renders/sweeps/demo
name: demo
base: ../quickstart.yaml        # relative to this file (or a shipped name: quickstart)
set:
  model.N: 100
  box.L: [15, 15, 15]
  initial.radius: 3.0
  integrator.t_end: 20
  output.observe_every: 0.5
  output.trajectory_every: 10
  render.every: null            # no movies in a sweep
grid:
  N_u: [1, 3]
  zeta: [0.1, 1.0]
samples: 2
replicas_per_job: 2             # both samples of a point in one job (one batch of kernels)
seed: 0
local:
  jobs: 2
