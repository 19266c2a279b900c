"""Command line: simulate, experiment, run, emulate. Bad input exits 2 with a clear message;
SIGINT / SIGTERM end `simulate` and `experiment` with 130 / 143, no traceback, nothing written.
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
    from mavswarm.experiments import EXPERIMENTS

    p = _Parser(prog="mavswarm", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="Monte-Carlo runs of a mission (offline engine)")
    s.add_argument("mission", type=Path)
    s.add_argument("--runs", type=_positive_int("--runs"))
    s.add_argument("--seed", type=_positive_int("--seed"))
    s.add_argument("--out", type=Path)
    e = sub.add_parser("experiment", help="reproduce a paper experiment with plots")
    e.add_argument("name", choices=sorted(EXPERIMENTS))
    e.add_argument("--runs", type=_positive_int("--runs"))
    e.add_argument("--seed", type=_positive_int("--seed"), default=0)
    e.add_argument("--out", type=Path)
    r = sub.add_parser("run", help="fly a mission live over MAVLink (embedded emulator or PX4)")
    r.add_argument("mission", type=Path)
    r.add_argument("--out", type=Path)
    em = sub.add_parser("emulate", help="start a stand-alone PX4-like emulator fleet",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog=_emulate_epilog())
    _add_emulate(em)
    for q in (s, e, r):
        q.add_argument("--quiet", action="store_true", help="no progress output")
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
    offline = args.command in ("simulate", "experiment")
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
    if args.command == "experiment":
        from mavswarm.experiments import EXPERIMENTS, run_experiment

        out = args.out or default_out(args.name)
        check_out(out)
        make, default_runs = EXPERIMENTS[args.name]
        for setting in make():
            setting.mission.check_memory(args.runs or default_runs)
        run_experiment(args.name, out, runs=args.runs, seed=args.seed, progress=not args.quiet)
        print(f"wrote {out}")
        return 0
    mission = load_mission(args.mission)
    out = args.out or default_out(args.command)
    check_out(out)
    if args.command == "simulate":
        from mavswarm.simulate_cmd import run_simulate

        if args.runs is not None:
            mission.check_memory(args.runs)
        summary = run_simulate(mission, out, args.runs, args.seed, progress=not args.quiet)
        print(f"wrote {out}: median rounds to {mission.metrics.fraction:.0%} within "
              f"{mission.metrics.arrival_radius_m:g} m = {summary['median_rounds_to_90pct']}, "
              f"final mean distance {summary['final_mean_distance_m']:.2f} m")
        return 0
    from mavswarm.twin.server import run_mission

    _check_live_limits(mission)
    with claim_out(out) as real:  # one writer per folder: a second `run` exits 2
        return run_mission(mission, real, progress=not args.quiet)


def _check_live_limits(mission) -> None:
    """A live run opens a socket per vehicle (and the embedded emulator one more each)."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = mission.agents.count + 64
    if soft != resource.RLIM_INFINITY and need > soft:
        raise MissionError(f"agents.count: {mission.agents.count} live vehicles need about "
                           f"{need} open files; this process may open {soft} (ulimit -n)")


if __name__ == "__main__":
    sys.exit(main())
