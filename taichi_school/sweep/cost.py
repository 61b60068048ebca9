"""What a sweep costs: agent-steps and wall time, from the benchmark's figures.

The time estimate of ``taichi-school sweep --dry-run`` divides each job's agent-steps
(samples x N x RK4 steps) by a rate in agent-steps per second: ``--rate`` when given,
else the mean rate of the sweep's jobs that ran already (run.json
``agent_steps_per_s``), else :data:`BENCHMARK_RATES`, the figures of
``python benchmarks/step.py`` on the 2-core development machine (docs/performance.md),
by replicas batched in one job.
"""
from __future__ import annotations

__all__ = ["BENCHMARK_RATES", "benchmark_rate", "format_duration"]

#: Agent-steps per second of one job on 2 CPU threads (f64, N = 3000, settled school) by
#: replicas in the job: docs/performance.md (2026-12-16; the middle of the measured
#: ranges, which drift by up to 1.5x on the shared development machine).
BENCHMARK_RATES = {1: 7.5e5, 8: 1.2e6}


def benchmark_rate(replicas: int) -> float:
    """The benchmark's rate for a job of ``replicas`` (the nearest measured batch size below)."""
    sizes = sorted(BENCHMARK_RATES)
    best = sizes[0]
    for size in sizes:
        if size <= replicas:
            best = size
    return BENCHMARK_RATES[best]


def format_duration(seconds: float) -> str:
    """``42 s``, ``12 min``, ``3.5 h``, ``12 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
