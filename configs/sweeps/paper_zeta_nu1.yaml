# The paper's zeta scan at N_u = 1, lambda = 9 (Ito & Uchida, gravity; Figs. 2-3):
# 100 samples of N = 3000 for t = 3000 at each zeta, averaged over t in [2500, 3000].
#   taichi-school sweep paper_zeta_nu1 --dry-run          # jobs, agent-steps, time
#   taichi-school sweep paper_zeta_nu1 --executor slurm --partition <yours> --time-min 1440
#   taichi-school sweep paper_zeta_nu1 --scale laptop     # 8 samples at 4 zeta (about 15 h on 2 cores)
# Full scale: 12 zeta x 100 samples x 3000 agents x 600,000 steps = 2.2e12 agent-steps (about 25 days on 2 cores, a day on 50 nodes).
name: paper_zeta_nu1
base: ../paper/nu1_lambda9_zeta0.1.yaml   # N = 3000, box 40x40x50, sphere of radius 8, t_end 3000
set:
  output.trajectory_every: 50      # frames for pictures and the trajectory MSD; analysis.h5 has the MSD
  output.checkpoint_every: 600
grid:
  zeta: [0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 1.5, 2.0]
samples: 100
replicas_per_job: 8                 # the engine's fastest batch on 2 cores (docs/performance.md)
seed: 1
max_agents_per_job: 2000000
slurm:
  time_min: 1440                    # a job of 8 x 3000 agents to t = 3000 takes about 1 day on 2 cores;
  cpus_per_task: 2                  #   longer jobs checkpoint and requeue at the limit
  mem_gb: 2
  signal_delay_s: 300
scales:
  laptop:
    grid: {zeta: [0.0, 0.1, 0.5, 2.0]}
    samples: 8
