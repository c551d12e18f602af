"""The ``opvc`` command line.

Every user-facing error (:class:`opvc_codegen.errors.OpvcError`) becomes one line on stderr and
exit status 2; so does an argparse usage error (one line naming ``--help``, not the usage block).
Diagnostics go through :mod:`logging` (logger ``opvc``, INFO to stderr).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import NoReturn, Sequence

from opvc_codegen.defaults import TOPP_BACKEND
from opvc_codegen.errors import OpvcError


def _print_json(obj) -> None:
    json.dump(obj, sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")


def _regions(regions) -> list[list[float]]:
    return [[round(float(a), 4), round(float(b), 4)] for a, b in regions]


# --------------------------------------------------------------------------------------- scenario
def cmd_scenario(args: argparse.Namespace) -> int:
    from opvc_codegen.scenario import builtin_scenario_text

    sys.stdout.write(builtin_scenario_text(args.name))
    return 0


def cmd_scenario_keys(args: argparse.Namespace) -> int:
    from opvc_codegen.scenario import key_listing

    sys.stdout.write(key_listing())
    return 0


# ------------------------------------------------------------------------------------------- topp
def topp_summary(off) -> dict:
    """The JSON object of ``opvc topp``."""
    from opvc_codegen import mvc

    prof = off.profile
    binding = [{"s0": round(a, 4), "s1": round(b, 4), "constraint": c}
               for a, b, c in mvc.binding_summary(prof) if c != "none"]
    return {
        "scenario": off.scenario.name,
        "T_nominal": float(prof.T),
        "T_true": float(off.profile_true.T),
        "solve_time_s": float(prof.solve_time_s),
        "solve_time_true_s": float(off.profile_true.solve_time_s),
        "ik_time_s": float(off.timings.get("ik_s", float("nan"))),
        "grid_points": int(len(prof.s)),
        "critical_points": off.critical_points,
        "critical_regions": _regions(off.critical_regions),
        "weighted_regions": _regions(off.weighted_regions),
        "weighting": {"criterion": off.weighting_criterion,  # [critical] criterion, w = w_high on:
                      "w_high_intervals": _regions(off.w_high_intervals)},
        "infeasible_regions": _regions(off.infeasible_regions),
        "binding": binding,
        "mass_scale": off.scenario.mass_scale,
        "payload_kg": off.scenario.payload_kg,
        "torque_limits": off.scenario.torque_limits,
    }


def cmd_topp(args: argparse.Namespace) -> int:
    from opvc_codegen.errors import ScenarioError
    from opvc_codegen.pipeline import cached_offline
    from opvc_runtime.app.commands import load_with_overrides, writable_file

    sc = load_with_overrides(args.scenario, args.set)
    if args.plot:
        writable_file(args.plot)  # before the pipeline, not after it
    if args.solver == "generated" and sc.topp_intervals != 1000:
        raise ScenarioError(
            f"the generated TOPP solver is built for K = 1000 intervals, the scenario has "
            f"topp_intervals = {sc.topp_intervals}: use --solver tridiag (any K) or set [grid] "
            "topp_intervals = 1000")
    off = cached_offline(sc, args.solver)  # backends of opvc_codegen.topp.solve_topp
    summary = topp_summary(off)
    summary["solver"] = args.solver
    if args.plot:
        from opvc_codegen.report import plot_topp

        plot_topp(off, args.plot)
        summary["plot"] = str(args.plot)
    if args.json:
        _print_json(summary)
        return 0
    print(f"scenario            {summary['scenario']}  (torque limits {summary['torque_limits']},"
          f" true masses x{summary['mass_scale']})")
    print(f"grid points         {summary['grid_points']}")
    print(f"T nominal           {summary['T_nominal']:.4f} s  (solved in {summary['solve_time_s']:.2f} s"
          f" by {summary['solver']})")
    print(f"T true model        {summary['T_true']:.4f} s  (solved in {summary['solve_time_true_s']:.2f} s)")
    print("critical points     " + (", ".join(
        f"s={p['s']:.3f} ({p['type']})" for p in summary["critical_points"]) or "none"))
    print("critical regions    " + (", ".join(
        f"[{a:.3f}, {b:.3f}]" for a, b in summary["critical_regions"]) or "none"))
    print("infeasible on true  " + (", ".join(
        f"[{a:.3f}, {b:.3f}]" for a, b in summary["infeasible_regions"]) or "none"))
    torque = [r for r in summary["binding"] if r["constraint"].startswith("torque")]
    print("torque limit binds  " + (", ".join(
        f"[{r['s0']:.3f}, {r['s1']:.3f}] {r['constraint']}" for r in torque) or "nowhere"))
    if args.plot:
        print(f"figure              {args.plot}")
    return 0


# ---------------------------------------------------------------------------------------- codegen
def cmd_codegen(args: argparse.Namespace) -> int:
    """Regenerate generated/ (or --check it), then rebuild the shared libraries from it."""
    from opvc_codegen.codegen import COMMITTED_QPS, main_codegen

    code = main_codegen(check=args.check)
    if code != 0 or args.check:
        return code
    from opvc_codegen.step import ARTIFACT
    from opvc_codegen.topp_grid import DEFAULT_K
    from opvc_codegen.topp_nlp import artifact_name
    from opvc_codegen.qp import qp_name
    from opvc_runtime.backend.build import build_all

    # the committed QP, the TOPP and the cylinder's compiled step (simulate's default engine)
    # through the one build step; `opvc build` compiles every built-in library
    only = ",".join([*(qp_name(N, rows, rows, n) for N, rows, n in COMMITTED_QPS), artifact_name(DEFAULT_K),
                     ARTIFACT])
    for b in build_all(only=only):
        print(f"built {b.path}" + (" (cached)" if b.cached else f" ({b.compile_s:.1f} s)"))
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    """Compile every built-in library into the build cache (parallel, cached ones skipped; the
    sources of those not committed generated first): the visible build step, so that the first test or run that loads a library does not compile it."""
    import resource
    import time

    from opvc_codegen.artifacts import cache_root
    from opvc_runtime.backend.build import build_all

    def cpu() -> float:  # the compilers' CPU seconds (children of this process)
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        return ru.ru_utime + ru.ru_stime

    def line(b) -> None:
        print(f"{b.name:<26} " + ("cached" if b.cached else f"{b.compile_s:6.2f} s"), flush=True)

    t0, c0 = time.perf_counter(), cpu()
    built = build_all(only=args.only, workers=args.jobs, report=line)
    compiled = [b for b in built if not b.cached]
    print(f"{len(built)} libraries in {cache_root()}: {len(compiled)} compiled, "
          f"{len(built) - len(compiled)} cached; {time.perf_counter() - t0:.1f} s wall, "
          f"{cpu() - c0:.1f} s compiler CPU")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from opvc_runtime.app.bench import bench_all, format_bench

    result = bench_all(n=args.n)
    if args.json:
        _print_json(result)
    else:
        print(format_bench(result))
    return 0


# ---------------------------------------------------------------------------------------- main
class OneLineParser(argparse.ArgumentParser):
    """argparse with usage errors as one line on stderr (exit 2), pointing at ``--help``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="opvc",
        description="Optimization-based path-velocity control: offline TOPP, generated solvers, DART simulation",
    )
    sub = p.add_subparsers(dest="command", required=True)

    sc = sub.add_parser("scenario", help="built-in scenarios")
    scs = sc.add_subparsers(dest="action", required=True)
    show = scs.add_parser("show", help="print a built-in scenario TOML (copy it and edit)")
    show.add_argument("name")
    show.set_defaults(func=cmd_scenario)
    keys = scs.add_parser("keys", help="every scenario key with its type, range and the reason")
    keys.set_defaults(func=cmd_scenario_keys)

    tp = sub.add_parser("topp", help="nominal and true-model TOPP, critical points, infeasible regions")
    tp.add_argument("scenario", help="built-in name (cylinder, zigzag) or path to a .toml file")
    tp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    tp.add_argument("--plot", metavar="FILE.png", help="save a figure like the paper's Fig. 1")
    tp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="override a scenario key, validated like the TOML (repeatable)")
    tp.add_argument("--solver", choices=("ipopt", "fatrop", "generated", "tridiag"), default=TOPP_BACKEND,
                    help="the generated tridiagonal interior point (any K; the default), in-process "
                         "IPOPT or fatrop, or the generated C fatrop solver (K = 1000)")
    tp.set_defaults(func=cmd_topp)

    cg = sub.add_parser("codegen", help="regenerate the C sources in generated/ (or --check them)")
    cg.add_argument("--check", action="store_true", help="exit 1 if generated/ is stale")
    cg.set_defaults(func=cmd_codegen)

    bd = sub.add_parser("build", help="compile every built-in library into the build cache (parallel; "
                        "skips cached ones; generates the sources of those not committed)")
    bd.add_argument("--only", metavar="PATTERN", help="only the libraries matching these shell patterns "
                    "(comma-separated, e.g. 'opvc_qp_*,opvc_step_panda_ct')")
    bd.add_argument("-j", "--jobs", type=int, default=None, metavar="K",
                    help="parallel compiles (default: the number of CPUs)")
    bd.set_defaults(func=cmd_build)

    bn = sub.add_parser("bench", help="generated C vs Python call vs reference solvers, side by side")
    bn.add_argument("--json", action="store_true")
    bn.add_argument("-n", type=int, default=20000, help="QP instances (default 20000)")
    bn.set_defaults(func=cmd_bench)

    from opvc_runtime.app.commands import add_online_commands

    add_online_commands(sub)
    __import__("opvc_runtime.app.sweep").app.sweep.add_sweep_command(sub)  # opvc sweep
    from opvc_runtime.app.circles import add_circles_command

    add_circles_command(sub)  # opvc circles
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
    except OpvcError as exc:
        print(f"opvc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `opvc topp cylinder | head`: the reader left, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
