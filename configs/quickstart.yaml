# Quickstart: a small school (300 fish) that runs in about a minute on 2 CPU cores.
# Unset keys take the paper's values (model) or the defaults in taichi_school/config/schema.py.
model:
  N: 300          # 300 agents instead of the paper's 3000
  N_u: 3          # interaction capacity (paper default)
  lambda: 9.0     # attraction strength during a fast-start (paper default)
  zeta: 0.5       # gravity (vertical damping) strength (default)
box:
  L: [20, 20, 20] # a smaller periodic box for the smaller school (paper: [40, 40, 50])
integrator:
  dt: 0.005       # RK4 step (paper)
  t_end: 60       # 60 time units instead of 3000: long enough to see the school settle
initial:
  kind: sphere
  radius: 4.0     # 300 agents in radius 4: ~1.1 agents per r_e^3, dense enough for one cluster
output:
  observe_every: 0.5    # record observables twice per time unit (default 1)
  trajectory_every: 5   # a trajectory frame every 5 time units (default 10)
render:
  every: 0.5            # movie.mp4 frame every 0.5 time units, latest.png, snapshot-final.png (default: none)
  size: [640, 360]      # small movie (default 1280x720)
