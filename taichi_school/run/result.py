"""What a run ends with: :class:`RunResult` and the process exit codes of ``taichi-school run``."""
from __future__ import annotations

import signal
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunResult", "EXIT_COMPLETED", "EXIT_FAILED", "EXIT_USAGE", "EXIT_SIGINT", "EXIT_SIGTERM"]

EXIT_COMPLETED = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SIGINT = 128 + signal.SIGINT    # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143


@dataclass
class RunResult:
    """What :func:`~taichi_school.run.run` did.

    Attributes
    ----------
    status : {"completed", "interrupted", "failed"}
        How the run ended.
    exit_code : int
        The process exit code: 0, 130 / 143 (SIGINT / SIGTERM) or 1.
    folder : pathlib.Path
        The run folder.
    message : str
        What to tell the user (printed by :func:`~taichi_school.run.run` unless ``log_result`` is False).
    """
    status: str
    exit_code: int
    folder: Path
    message: str = ""
