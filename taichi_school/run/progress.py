"""Progress of a run: a tqdm bar on a terminal, a log line every 5 % otherwise."""
from __future__ import annotations

import datetime as _dt
import sys
import time


class Progress:
    """A tqdm bar on a terminal, else a plain log line every ~5 % of the run.

    ``mode``: "bar", "log", "none" or "auto" (a bar when stderr is a terminal, else log)."""

    def __init__(self, run, mode: str):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.run = run
        self.mode = mode
        self.bar = None
        self.t_start = self.run.time_of(self.run.start_step)
        self.duration = (self.run.end_step - self.run.start_step) * self.run.dt
        self.next_log = 0.05
        self.mark = None  # (wall, step) after the first chunk (compile excluded from rates)
        if mode == "bar":
            from tqdm import tqdm
            done = (self.run.sim.step_count - self.run.start_step) * self.run.dt
            self.bar = tqdm(total=round(self.duration, 9), initial=round(done, 9), unit="tau0",
                            file=sys.stderr, dynamic_ncols=True, leave=True,
                            bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}{postfix}]",
                            desc=self.run.cfg.name or "run")
            self.next_log = 2.0

    def rate(self, step: int) -> float | None:
        if self.mark is None:
            return None
        wall = time.perf_counter() - self.mark[0]
        if wall <= 0 or step <= self.mark[1]:
            return None
        return (step - self.mark[1]) * self.run.agents / wall

    def update(self, step: int) -> None:
        if self.mark is None:
            self.mark = (time.perf_counter(), step)
            rate = None
        else:
            rate = self.rate(step)
        done = (step - self.run.start_step) * self.run.dt
        if self.bar is not None:
            if rate is not None:
                self.bar.set_postfix_str(f"{rate:.3g} agent-steps/s", refresh=False)
            if step >= self.run.end_step:
                self.bar.n = self.bar.total
                self.bar.refresh()
            else:
                self.bar.update(round(done - self.bar.n, 9))
            return
        if self.mode != "log" or self.duration <= 0:
            return
        frac = done / self.duration
        if frac + 1e-12 < self.next_log or frac >= 1.0:
            return
        while self.next_log <= frac + 1e-12:
            self.next_log += 0.05
        eta = ""
        if rate:
            left = (self.run.end_step - step) * self.run.agents / rate
            eta = f", ETA {_dt.timedelta(seconds=round(left))}"
        rate_text = f", {rate:.3g} agent-steps/s" if rate else ""
        self.run.log(f"t = {self.run.time_of(step):.6g}/{self.run.time_of(self.run.end_step):.6g} "
                     f"({100 * frac:.0f}%){rate_text}{eta}")

    def write(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
