"""``python -m taichi_school ...`` and the ``taichi-school`` console script.

The SIGINT/SIGTERM handlers come first, before the imports (NumPy, pydantic, h5py, later
Taichi): a signal at any moment leads to a clean stop (:mod:`taichi_school.run.signals`)."""
import sys


def main() -> int:
    """Install the early signal handlers, then run the command line; returns the exit code."""
    from .run.signals import EarlyStop, early_stop_line, install_early
    install_early()
    try:
        from .cli import main as cli_main
        return cli_main()
    except EarlyStop as exc:
        print(early_stop_line(exc.signum), file=sys.stderr, flush=True)
        return 128 + int(exc.signum)


if __name__ == "__main__":
    sys.exit(main())
