"""Command line: simulate, experiment, run, plot, mission, emulate. Bad input exits 2 with a
clear message."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mavswarm.mission import MissionError, load_mission
from mavswarm.report import check_out, default_out


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 already; keep one format
        self.print_usage(sys.stderr)
        self.exit(2, f"mavswarm: error: {message}\n")


def _positive_int(flag: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer, got {text!r}") from None
        if value < 0 or (flag == "--runs" and value == 0):
            raise argparse.ArgumentTypeError(f"{flag} must be positive, got {text!r}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of the `mavswarm` command."""
    from mavswarm import __version__
    from mavswarm.experiments import EXPERIMENTS

    p = _Parser(prog="mavswarm", description=__doc__)
    p.add_argument("--version", action="version", version=f"mavswarm {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    out_help = "output folder, new or empty (default: a new folder runs/<command>-<time>-<pid>)"
    s = sub.add_parser("simulate", help="Monte-Carlo runs of a mission (offline engine)")
    s.add_argument("mission", type=Path, help="mission YAML file")
    s.add_argument("--runs", type=_positive_int("--runs"),
                   help="Monte-Carlo runs (default: the mission's `runs`)")
    s.add_argument("--seed", type=_positive_int("--seed"),
                   help="seed of all randomness (default: the mission's `seed`)")
    s.add_argument("--keep-trajectories", type=_positive_int("--keep-trajectories"), default=1,
                   metavar="K", help="keep every position of the first K runs for the maps "
                   "and the animation of run 0; 0 = none (default: 1)")
    s.add_argument("--out", type=Path, help=out_help)
    e = sub.add_parser("experiment", help="reproduce a paper experiment with plots")
    e.add_argument("name", choices=sorted(EXPERIMENTS), help="which experiment")
    e.add_argument("--runs", type=_positive_int("--runs"),
                   help="runs per setting (default: the paper's: "
                   + ", ".join(f"{k} {v[1]}" for k, v in sorted(EXPERIMENTS.items())) + ")")
    e.add_argument("--seed", type=_positive_int("--seed"), default=0,
                   help="seed of all randomness (default: 0)")
    e.add_argument("--out", type=Path, help=out_help)
    r = sub.add_parser("run", help="fly a mission live over MAVLink (embedded emulator or PX4)")
    r.add_argument("mission", type=Path, help="mission YAML file")
    r.add_argument("--out", type=Path, help=out_help)
    pl = sub.add_parser("plot", help="redraw every figure of a run, simulate or experiment "
                        "folder from its CSV/JSON files")
    pl.add_argument("folder", type=Path, help="an output folder of simulate, experiment or run")
    pl.add_argument("--frames", type=_positive_int("--frames"), default=120,
                    help="at most this many animation frames; 0 = no animation (default: 120)")
    mi = sub.add_parser("mission", help="check a mission file, or print the mission reference")
    mi.add_argument("file", type=Path, nargs="?",
                    help="mission YAML to check; prints every key with its effective value")
    mi.add_argument("--reference", action="store_true",
                    help="print the reference of every mission key (Markdown, from the schema)")
    mi.add_argument("--out", type=Path, help="write the output to this file instead of stdout "
                    "(default: stdout)")
    em = sub.add_parser("emulate", help="start a stand-alone PX4-like emulator fleet",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_emulate_epilog())
    _add_emulate(em)
    for q in (s, e, r, pl, mi, em):
        q.add_argument("--quiet", action="store_true",
                       help="no progress output (errors and the closing line still print)")
    return p


def _emulate_epilog() -> str | None:
    try:
        from sim_backend.cli import EPILOG
    except ImportError:
        return None
    return EPILOG


def _add_emulate(parser: argparse.ArgumentParser) -> None:
    try:
        from sim_backend.cli import add_emulate_arguments
    except ImportError:
        return
    add_emulate_arguments(parser)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except (MissionError, FileExistsError) as exc:
        print(f"mavswarm: error: {exc}", file=sys.stderr)
        return 2


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "emulate":
        from sim_backend.cli import run_emulate

        return run_emulate(args)
    if args.command == "plot":
        return _plot(args)
    if args.command == "mission":
        from mavswarm.mission_reference import run_mission_command

        return run_mission_command(args.file, args.reference, args.out)
    if args.command == "experiment":
        from mavswarm.experiments import BASE, run_experiment

        out = args.out or default_out(args.name)
        check_out(out)
        summary = run_experiment(args.name, out, runs=args.runs, seed=args.seed,
                                 progress=not args.quiet)
        print(f"wrote {out}: {len(summary['settings'])} settings x {summary['runs']} runs, "
              f"seed {summary['seed']}, target {BASE.metrics.fraction:.0%} within "
              f"{BASE.metrics.arrival_radius_m:g} m")
        return 0
    mission = load_mission(args.mission)
    out = args.out or default_out(args.command)
    check_out(out)
    if args.command == "simulate":
        from mavswarm.report import target_tag
        from mavswarm.simulate_cmd import run_simulate

        summary = run_simulate(mission, out, args.runs, args.seed, progress=not args.quiet,
                               keep_trajectories=args.keep_trajectories)
        tag = target_tag(mission.metrics.fraction)
        print(f"wrote {out}: median rounds to {mission.metrics.fraction:.0%} within "
              f"{mission.metrics.arrival_radius_m:g} m = {summary[f'median_rounds_to_{tag}']}, "
              f"final mean distance {summary['final_mean_distance_m']:.2f} m")
        return 0
    from mavswarm.twin.server import run_mission

    code = run_mission(mission, out, progress=not args.quiet)
    _draw_run(out)
    return code


def _draw_run(out: Path) -> None:
    """The live run's figures from its files, after the vehicles have landed; a failure to
    draw (or a Ctrl-C while drawing) costs the figures, never the flight's exit code."""
    from mavswarm.plots import PlotError, redraw

    try:
        redraw(out)
    except (PlotError, OSError, ValueError) as exc:
        print(f"mavswarm: warning: figures not drawn: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print("mavswarm: warning: figures not drawn (interrupted); `mavswarm plot "
              f"{out}` draws them", file=sys.stderr)


def _plot(args: argparse.Namespace) -> int:
    from mavswarm.plots import PlotError, redraw

    try:
        paths = redraw(args.folder, animation_frames=args.frames)
    except PlotError as exc:
        print(f"mavswarm: error: {exc}", file=sys.stderr)
        return 2
    print(f"redrew {len(paths)} files in {args.folder}: "
          + ", ".join(sorted(p.name for p in paths)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
