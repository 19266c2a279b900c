"""Command line: simulate, sweep, experiment, run, plot, mission, emulate. Bad input exits 2
with a clear message; SIGINT / SIGTERM end `simulate` with 130 / 143, no traceback, nothing
written, and `sweep` / `experiment` with 130 / 143 keeping every finished unit (resumable).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from mavswarm.mission import MAX_RUNS, MAX_SEED, MissionError, load_mission
from mavswarm.report import OutputError, check_out, claim_out, default_out
from mavswarm.safe_yaml import InputFileError, cut, short

EXIT_BAD_INPUT = 2


class Interrupted(BaseException):
    """SIGINT / SIGTERM during an offline command; `code` is 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.code = 128 + signum


def _interrupt(signum: int, _frame: object) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not cut the clean-up
        signal.signal(sig, signal.SIG_IGN)
    raise Interrupted(signum)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 already; keep one format
        self.print_usage(sys.stderr)
        self.exit(2, f"mavswarm: error: {cut(message, 300)}\n")  # never a whole hostile value


def _positive_int(flag: str):
    hi = MAX_RUNS if flag == "--runs" else MAX_SEED

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer, got "
                                             f"{short(text)}") from None
        if value < 0 or (flag == "--runs" and value == 0):
            raise argparse.ArgumentTypeError(f"{flag} must be positive, got {short(text)}")
        if value > hi:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {hi}, got {short(text)}")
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
                   help="runs per setting (default: the paper's, from the sweep file)")
    e.add_argument("--seed", type=_positive_int("--seed"), default=0,
                   help="seed of all randomness (default: 0)")
    e.add_argument("--out", type=Path, help=out_help)
    from mavswarm.sweeps.cli import add_dask_arguments, add_sweep_parser

    add_dask_arguments(e, _positive_int("--workers"))
    add_sweep_parser(sub, _positive_int("--runs"))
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
    for q in (s, e, r, sub.choices["sweep"], pl, mi, em):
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
    offline = args.command in ("simulate", "experiment", "sweep")
    old = {}
    if offline:
        old = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _dispatch(args)
    except (MissionError, OutputError, InputFileError, FileExistsError) as exc:
        print(f"mavswarm: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Interrupted as exc:
        print(f"mavswarm: interrupted by {exc}; nothing written", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:  # before the handler was installed
        print("mavswarm: interrupted by SIGINT", file=sys.stderr)
        return 130
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "emulate":
        from sim_backend.cli import run_emulate

        return run_emulate(args)
    if args.command == "sweep":
        from mavswarm.sweeps.cli import run_sweep_command

        return run_sweep_command(args)
    if args.command == "experiment":
        from mavswarm.experiments import run_experiment_command

        return run_experiment_command(args)
    if args.command == "plot":
        return _plot(args)
    if args.command == "mission":
        from mavswarm.mission_reference import run_mission_command

        return run_mission_command(args.file, args.reference, args.out)
    mission = load_mission(args.mission)
    out = args.out or default_out(args.command)
    check_out(out)
    if args.command == "simulate":
        from mavswarm.report import target_tag
        from mavswarm.simulate_cmd import run_simulate

        if args.runs is not None:
            mission.check_memory(args.runs)
        summary = run_simulate(mission, out, args.runs, args.seed, progress=not args.quiet,
                               keep_trajectories=args.keep_trajectories)
        tag = target_tag(mission.metrics.fraction)
        print(f"wrote {out}: median rounds to {mission.metrics.fraction:.0%} within "
              f"{mission.metrics.arrival_radius_m:g} m = {summary[f'median_rounds_to_{tag}']}, "
              f"final mean distance {summary['final_mean_distance_m']:.2f} m")
        return 0
    from mavswarm.plots.workers import FigureWorkers
    from mavswarm.twin.server import TwinOptions, run_mission

    _check_live_limits(mission)
    # one writer per folder (a second `run` exits 2); the figure workers load matplotlib
    # once the links are open (while the vehicles start up and fly), start drawing once the
    # rounds are written (while the vehicles land) and draw the parts side by side
    with claim_out(out) as real, FigureWorkers() as workers:
        code = run_mission(mission, real, progress=not args.quiet,
                           options=TwinOptions(on_links_open=workers.release,
                                               on_rounds_end=workers.start))
        _draw_run(real, workers)
    return code


def _check_live_limits(mission) -> None:
    """A live run opens a socket per vehicle (and the embedded emulator one more each)."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = mission.agents.count + 64
    if soft != resource.RLIM_INFINITY and need > soft:
        raise MissionError(f"agents.count: {mission.agents.count} live vehicles need about "
                           f"{need} open files; this process may open {soft} (ulimit -n)")


def _draw_run(out: Path, workers) -> None:
    """The live run's figures from its files (by `workers`, a `plots.workers.FigureWorkers`),
    after the vehicles have landed; a failure to draw (or a Ctrl-C while drawing) costs the
    figures, never the flight's exit code."""
    from mavswarm.plots import PlotError

    try:
        workers.redraw(out)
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
