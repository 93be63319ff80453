"""Command line: `mmjax simulate | mc | sweep | tune | replay | merge | report`.

The CLI only parses arguments and calls library functions.
"""

from __future__ import annotations

import argparse
import sys

from mmjax.runtime import use_all_cores
from mmjax.config.validation import ConfigError, apply_overrides, load_config
from mmjax.engine.journal import ConfigMismatch


def _raw_config(args) -> dict:
    raw = load_config(args.config) if getattr(args, "config", None) else {}
    return apply_overrides(raw, getattr(args, "set", None))


def _cmd_simulate(args):
    from mmjax.config.validation import validate
    from mmjax.jobs.simulate import simulate

    cfg = validate(_raw_config(args))  # refuse bad input before anything compiles
    res = simulate(cfg, out_dir=args.out)
    print(res.summary())
    print(f"results: {res.path}")
    for p in res.figures:
        print(f"figure:  {p}")


def _shard(text: str) -> tuple[int, int]:
    try:
        rank, world = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected RANK/WORLD such as 0/4, got {text!r}") from None
    if world < 1 or not 0 <= rank < world:
        raise argparse.ArgumentTypeError(f"expected 0 <= RANK < WORLD, got {text!r}")
    return rank, world


def _print_chunked_run(res, summary: str):
    """What a Monte Carlo or sweep run prints: summary, timings, where the files are."""
    print(summary)
    print(f"compile {res.compile_seconds:.1f} s, run {res.run_seconds:.1f} s for {res.chunks_run} chunks "
          f"({res.sample_steps_per_second:.3g} sample-steps/s)")  # fmt: skip
    print(f"results: {res.path}")
    for p in res.figures:
        print(f"report:  {p}")


def _cmd_mc(args):
    from mmjax.jobs.montecarlo import resolve_mc_config, run_mc
    from mmjax.store.montecarlo import summary_text

    cfg = resolve_mc_config(load_config(args.config), args.samples, args.set)
    res = run_mc(cfg, out_dir=args.out, shard=args.shard)
    _print_chunked_run(res, summary_text(res.path))


def _cmd_replay(args):
    from mmjax.jobs.montecarlo import replay_sample

    traj, metrics, stored, figs = replay_sample(args.results, args.sample, args.variant, args.out)
    for k in ("rms_total_late", "rms_z1_late", "peak_tau", "status"):
        print(f"{k:>16}: replayed {metrics[k]}  stored {stored[k]}")
    for p in figs:
        print(f"figure:  {p}")


def _cmd_merge(args):
    from mmjax.store.montecarlo import merge_mc, summary_text

    path, complete = merge_mc(args.parts, args.out)
    print(summary_text(path))
    if not complete:
        print(
            "warning: some chunks are missing from all parts; rerun the missing shards",
            file=sys.stderr,
        )


def _file_kind(path) -> str | None:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("kind")
    except OSError:
        return None


def _cmd_report(args):
    """Figures and tables of any results file: Monte Carlo, sweep or tuning."""
    kind = _file_kind(args.results)
    if kind == "mmjax.sweep":
        from mmjax.reports.sweep import report_sweep as report
        from mmjax.reports.sweep import summary_text
    elif kind == "mmjax.tune":
        from mmjax.store.tune import report_tune as report
        from mmjax.store.tune import summary_text
    else:
        from mmjax.store.montecarlo import report_mc as report
        from mmjax.store.montecarlo import summary_text
    print(summary_text(args.results))
    for p in report(args.results, args.out):
        print(f"report:  {p}")


def _cmd_sweep(args):
    from mmjax.jobs.sweep import resolve_sweep_config, run_sweep
    from mmjax.reports.sweep import summary_text

    cfg = resolve_sweep_config(load_config(args.config), args.samples, args.set)  # refused before compiling
    res = run_sweep(cfg, out_dir=args.out)
    _print_chunked_run(res, summary_text(res.path))


def _cmd_tune(args):
    from mmjax.config.validation import validate
    from mmjax.jobs.tune import run_tune

    cfg = validate(_raw_config(args))  # the [tune] section is refused here, before anything compiles
    res = run_tune(cfg, out_dir=args.out)
    print(res.summary)
    print(f"results: {res.path}")
    print(f"tuned gains: {res.gains_toml} (config snippet), {res.config_toml} (whole config, for mmjax mc)")
    for p in res.figures:
        print(f"report:  {p}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mmjax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="one scenario (the paper's by default), HDF5 + Fig. 2–4")
    s.add_argument("--config", help="TOML config (default: the paper's scenario)")
    s.add_argument("--out", help="output folder (default results/<run.name>)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a config value, e.g. controller.c1=8 or observer=none")  # fmt: skip
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("mc", help="Monte Carlo robustness run (resumable), per-sample metrics to HDF5")
    s.add_argument("config", help="TOML config with [uncertainty] and [mc] sections")
    s.add_argument("--samples", type=int, help="number of samples (overrides mc.samples)")
    s.add_argument("--out", help="output folder (default results/<run.name>)")
    s.add_argument("--shard", type=_shard, default=(0, 1), metavar="RANK/WORLD",
                   help="run only the chunks c with c %% WORLD == RANK (join with `mmjax merge`)")  # fmt: skip
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[], help="override a config value")
    s.set_defaults(func=_cmd_mc)

    s = sub.add_parser("replay", help="re-simulate one Monte Carlo sample with full trajectories")
    s.add_argument("results", help="mc.h5 results file")
    s.add_argument("--sample", type=int, required=True, help="sample index")
    s.add_argument("--variant", help="observer variant (default: the first of the run)")
    s.add_argument("--out", help="figure folder (default next to the results file)")
    s.set_defaults(func=_cmd_replay)

    s = sub.add_parser("merge", help="join the results files of --shard runs into one")
    s.add_argument("parts", nargs="+", help="mc.h5 files of the shards")
    s.add_argument("--out", required=True, help="merged results file (.h5)")
    s.set_defaults(func=_cmd_merge)

    s = sub.add_parser("report", help="histograms and percentile tables from a results file")
    s.add_argument("results", help="mc.h5 or sweep.h5 results file")
    s.add_argument("--out", help="output folder (default next to the results file)")
    s.set_defaults(func=_cmd_report)

    s = sub.add_parser("sweep", help="gain / uncertainty sweep (grid, random, Latin hypercube), resumable, heatmaps")
    s.add_argument("config", help="TOML config with a [sweep] section (see sweeps/sweep_*.toml)")
    s.add_argument("--samples", type=int, help="Monte Carlo samples per design point (overrides mc.samples)")
    s.add_argument("--out", help="output folder (default results/<run.name>)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[], help="override a config value")
    s.set_defaults(func=_cmd_sweep)

    s = sub.add_parser("tune", help="gradient tuning of c1, k, L0 (h, eta, phi) through the rollout (optax)")
    s.add_argument("config", help="TOML config with [uncertainty] and [tune] sections (see sweeps/tune_*.toml)")
    s.add_argument("--out", help="output folder (default results/<run.name>)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[], help="override a config value")
    s.set_defaults(func=_cmd_tune)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    use_all_cores()
    try:
        args.func(args)
    except ConfigError as e:
        print(f"mmjax: config error: {e}", file=sys.stderr)
        return 2
    except (ConfigMismatch, ValueError, FileNotFoundError) as e:
        print(f"mmjax: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
