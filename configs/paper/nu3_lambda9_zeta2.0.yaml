# Ito & Uchida (EPL, gravity): N_u = 3, lambda = 9, zeta = 2.0; the paper's N = 3000 school.
model:          # r_e, r_b, r_a, v0, v_r, v_a, tau, tau0: the paper's values (defaults)
  N: 3000
  N_u: 3
  lambda: 9.0
  zeta: 2.0
box:
  L: [40, 40, 50]
integrator:
  dt: 0.005
  t_end: 3000     # the paper averages over t in [2500, 3000]
initial:
  kind: sphere
  # The paper does not give the initial sphere radius (it picks one per (N_u, lambda)
  # so that a single cluster forms at zeta = 0). Radius 8 is OUR choice: density
  # ~1.4 agents per r_e^3, so nearly every agent starts with N_u neighbours within
  # r_e and the school starts as one cluster.
  radius: 8.0
  heading: [1, 0, 0]  # all agents start along +x at speed v0
ensemble:
  replicas: 1     # the paper averages 100 samples: raise this (e.g. --set ensemble.replicas=8)
  seed: 0
analysis:         # the paper's measurements over its averaging window, made during the run
  start: 2500     # MSD origins and density snapshots from t = 2500 on
  msd_every: 0.05 # c_z samples for the vertical MSD (fit range [5, 50])
  density_every: 1.0
  swirl_every: 1.0
