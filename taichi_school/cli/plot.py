"""``taichi-school plot``: arguments and handler."""
from __future__ import annotations

from ..analysis.plots import AUTO_TITLE, FIGURES, make_figure, require_matplotlib, save_figure


def add_plot_arguments(p) -> None:
    """Arguments of ``taichi-school plot``."""
    from .analyze import add_common_arguments
    add_common_arguments(p)
    p.add_argument("--figure", required=True, choices=FIGURES,
                   help="figure type: pm (p_m vs zeta), order-size (P, M, R_o, S_a vs zeta with the "
                        "cylinder theory), density (cross-section maps), msd (vertical MSD, log-log), "
                        "axis (vortex axis Theta_z)")
    p.add_argument("-o", "--out", default=None, metavar="OUT",
                   help="write OUT.png and OUT.pdf (default: plot-<figure>)")
    p.add_argument("--dpi", type=int, default=150, help="PNG resolution (default: 150)")
    p.add_argument("--title", nargs="?", const=AUTO_TITLE, default=None, metavar="TEXT",
                   help="add a title: TEXT, or without TEXT one naming the figure, the state point "
                        "and the window (default: no title, as journals want)")
    p.add_argument("--density-range", nargs=2, type=float, default=None, metavar=("VMIN", "VMAX"),
                   help="colour range of --figure density in r_e^-2, shared by all panels "
                        "(default: 0 to the largest value of any panel)")


def cmd_plot(args) -> int:
    """``taichi-school plot``: draw one figure type into OUT.png and OUT.pdf."""
    from .analyze import collect, print_notes, print_written
    require_matplotlib()  # fail early, before reading the runs
    analysis = collect(args, want_density=args.figure == "density")
    fig = make_figure(args.figure, analysis, title=args.title, density_range=args.density_range)
    paths = save_figure(fig, args.out or f"plot-{args.figure}", dpi=args.dpi)
    print_notes(analysis)
    print_written(paths)
    return 0
