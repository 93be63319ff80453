"""Command line: mmjax simulate, mc, sweep, tune, worst, rare, verify, sensitivity, replay, merge, assemble,
repair, compare, report, config.

The CLI parses arguments, calls the Python API (`mmjax.api`) and prints. An
error ends as one line on stderr naming the file, key or argument, never a
traceback (``--debug`` shows it), with these exit codes:

    0  done
    2  usage or config error (bad argument or key; an output folder of another config, or in use)
    3  unreadable or wrong input file (config TOML, results file)
    4  the run failed (an error while running; the message says what; --debug for the traceback)
    5  done, but the estimates disagree: mmjax rare with method = "both" wrote its results, and subset
       simulation's and importance sampling's intervals do not overlap (at least one is wrong)
    130 interrupted (Ctrl-C): finished chunks are kept, rerun the same command to resume

``-v`` / ``-q`` set the log level (`logging`, logger ``mmjax``): progress and
compile times go there. ``--plugin MODULE`` imports a module first (e.g. one that calls
`mmjax.register_model` or `mmjax.register_controller`): a module name (found on the Python path, then in
the current folder) or a file path (``--plugin ./my_law.py``); so is every ``mmjax.models`` and
``mmjax.laws`` entry point.
These global flags go before or after the command's name (``mmjax -q mc CFG`` or
``mmjax mc CFG -q``); given on both sides, ``-v`` counts and ``--plugin`` collects.
``--version`` prints the versions of mmjax, JAX and jaxlib.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import sys
import traceback
from importlib import metadata

from mmjax import api
from mmjax.api import ConfigError, ConfigMismatch, FolderLocked, OutputError, ResultsFileError

EXIT_USAGE, EXIT_INPUT, EXIT_RUN, EXIT_DISAGREE, EXIT_INTERRUPTED = 2, 3, 4, 5, 130

ENTRY_POINT_GROUPS = ("mmjax.models", "mmjax.laws")  # user models; user controllers and observers


def _shard(text: str) -> tuple[int, int] | str:
    if text == "auto":  # from the scheduler's environment, resolved by the API
        return text
    try:
        rank, world = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected RANK/WORLD such as 0/4, got {text!r}") from None
    if world < 1 or not 0 <= rank < world:
        raise argparse.ArgumentTypeError(f"expected 0 <= RANK < WORLD, got {text!r}")
    return rank, world


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _print_files(result, what="report"):
    print(f"results: {result.path}")
    for p in result.figures:
        print(f"{what + ':':<8} {p}")


def _cmd_simulate(args):
    res = api.simulate(args.config, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    _print_files(res, "figure")


def _cmd_mc(args):
    res = api.monte_carlo(
        args.config, samples=args.samples, out=args.out, overrides=args.set, shard=args.shard, overwrite=args.overwrite
    )
    print(res.summary())
    print(res.times.text())
    if res.path is not None:
        _print_files(res)


def _cmd_assemble(args):
    res = api.assemble(args.folder, allow_partial=args.allow_partial)
    print(res.summary())
    _print_files(res)


def _cmd_sweep(args):
    res = api.sweep(args.config, samples=args.samples, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    print(res.times.text())
    _print_files(res)


def _cmd_tune(args):
    res = api.tune(args.config, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    print(f"tuned gains: {res.gains_toml} (config snippet), {res.config_toml} (whole config, for mmjax mc)")
    _print_files(res)


def _cmd_worst(args):
    res = api.worst_case(args.config, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    _print_files(res)


def _cmd_rare(args):
    res = api.rare_event(args.config, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    _print_files(res)
    if res.agreement == "disjoint":
        print("mmjax: subset simulation's and importance sampling's intervals do not overlap", file=sys.stderr)
        return EXIT_DISAGREE
    return 0


def _cmd_verify(args):
    res = api.verify(
        args.config,
        spec=args.spec,
        bound=args.bound,
        confidence=args.confidence,
        out=args.out,
        overrides=args.set,
        overwrite=args.overwrite,
    )
    print(res.summary())
    _print_files(res)


def _cmd_sensitivity(args):
    res = api.sensitivity(args.source, out=args.out, overrides=args.set, overwrite=args.overwrite)
    print(res.summary())
    _print_files(res)


def _cmd_replay(args):
    res = api.replay(args.results, args.sample, variant=args.variant, out=args.out)
    print(res.summary())
    for p in res.figures:
        print(f"figure:  {p}")


def _cmd_merge(args):
    res = api.merge(args.parts, args.out, allow_partial=args.allow_partial)
    print(res.summary())
    if not res.complete:
        print("warning: a partial file (--allow-partial): some chunks are in none of the shards", file=sys.stderr)


def _cmd_repair(args):
    for path in args.results:
        print(api.repair(path).summary())


def _cmd_compare(args):
    res = api.compare(
        args.source,
        args.other,
        variants=args.variants,
        samples=args.samples,
        out=args.out,
        overrides=args.set,
        overwrite=args.overwrite,
        formats=args.format,
        dpi=args.dpi,
    )
    print(repr(res))
    for p in res.files:
        print(f"report:  {p}")


def _cmd_report(args):
    paths = api.report(args.results, args.out, formats=args.format, dpi=args.dpi)
    print(api.load(args.results).summary())
    for p in paths:
        print(f"report:  {p}")


def _cmd_config(args):
    print(api.resolved_config_toml(args.source, args.set), end="")


# the global flags: dest -> (option strings, default, argparse keywords)
GLOBAL_FLAGS = {
    "plugin": (
        ("--plugin",),
        [],
        dict(
            action="append",
            metavar="MODULE",
            help="import MODULE first (e.g. one that registers a model or a law): a "
            "module name (on the Python path or in the current folder) or a .py file",
        ),
    ),
    "verbose": (("-v", "--verbose"), 0, dict(action="count", help="more log output (-vv: debug)")),
    "quiet": (("-q", "--quiet"), False, dict(action="store_true", help="only warnings and errors")),
    "debug": (("--debug",), False, dict(action="store_true", help="show the traceback of an error")),
}
AFTER = "_after"  # suffix of the dests of the global flags given after the command's name


def _global_flags(parser: argparse.ArgumentParser, suffix: str = "") -> None:
    """-v, -q, --debug, --plugin: on the main parser (suffix "", with defaults) and on each command's
    (suffix AFTER, defaults suppressed, so that only flags given there appear; `_merge_global` joins them)."""
    for dest, (flags, default, kwargs) in GLOBAL_FLAGS.items():
        parser.add_argument(*flags, dest=dest + suffix, default=argparse.SUPPRESS if suffix else default, **kwargs)


def _merge_global(args: argparse.Namespace) -> argparse.Namespace:
    """The global flags given after the command's name added to those given before it."""
    for name in GLOBAL_FLAGS:
        if hasattr(args, name + AFTER):
            after = getattr(args, name + AFTER)
            delattr(args, name + AFTER)
            before = getattr(args, name)
            setattr(args, name, before + after if name in ("plugin", "verbose") else before or after)
    return args


def _version() -> str:
    v = api.versions()
    return f"mmjax {v['mmjax']} (jax {v['jax']}, jaxlib {v['jaxlib']})"


# the config sections whose keys `mmjax <command> --help` lists (every key: `mmjax config`, the config reference):
# each job's sections as the table of job kinds (`mmjax.kinds`) records them; compare runs a Monte Carlo job
HELP_SECTIONS = {**{k.name: k.sections for k in api.KINDS.values()}, "compare": ("mc",)}


def keys_epilog(command: str) -> str:
    """The keys of `command`'s config sections (`HELP_SECTIONS`) as `api.SECTION_KEYS` declares them: a line
    each with its default, unit and meaning ("" for a command without a section)."""
    blocks = []
    for section in HELP_SECTIONS.get(command, ()):
        keys = api.SECTION_KEYS[section]
        if section == "sweep.axes":
            head = "keys of each [[sweep.axes]] table:"
        elif section == "uncertainty":
            head = "[uncertainty] keys (what each sample draws; unset: not drawn; its tables: the config reference):"
        else:
            head = f"[{section}] keys (--set {section}.KEY=VALUE; every key: mmjax config):"
        left = {k: f"{k} = {_toml_default(key.default)}" for k, key in keys.items()}
        width = min(max(map(len, left.values())), 44)
        lines = [head]
        for k, key in keys.items():
            unit = "" if key.unit == api.NO_UNIT else f" [{key.unit}]"
            choices = f"; one of: {', '.join(map(str, key.choices))}" if isinstance(key.choices, (tuple, list)) else ""
            lines.append(f"  {left[k]:<{width}}  {key.meaning}{unit}{choices}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _toml_default(v) -> str:
    """A default as TOML writes it (unset: no default, resolved or required)."""
    if v is None:
        return "unset"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_default(x) for x in v) + "]"
    return "inf" if v == float("inf") else repr(v)


def _with_keys(command: str, kwargs: dict) -> dict:
    """`kwargs` of a command's parser with its section's keys (`keys_epilog`) after its epilog, kept as written."""
    keys = keys_epilog(command)
    if not keys:
        return kwargs
    epilog = "\n\n".join(x for x in (kwargs.get("epilog"), keys) if x)
    return {**kwargs, "epilog": epilog, "formatter_class": argparse.RawDescriptionHelpFormatter}


def build_parser() -> argparse.ArgumentParser:
    """The parser. Its namespace keeps the global flags given after the command's name apart (``*_after``);
    `parse_args` joins them to those given before."""
    p = argparse.ArgumentParser(
        prog="mmjax",
        description=" ".join(__doc__.split("\n\n")[0].split()),
        epilog="exit codes: 0 done, 2 usage or config error, 3 unreadable or wrong input "
        "file, 4 run failed, 5 rare: the two methods' intervals do not overlap, "
        "130 interrupted",
    )
    p.add_argument("--version", action="version", version=_version(), help="print the versions of mmjax, JAX, jaxlib")
    _global_flags(p)
    common = argparse.ArgumentParser(add_help=False)
    _global_flags(common, AFTER)
    sub = p.add_subparsers(dest="command", required=True)

    def command(name, **kwargs):  # every command takes the global flags after its name, too
        return sub.add_parser(name, parents=[common], **_with_keys(name, kwargs))

    def overrides(s):
        s.add_argument(
            "--set",
            action="append",
            metavar="KEY=VALUE",
            default=[],
            help="override a config value, e.g. controller.c1=8 or observer=none",
        )
        s.add_argument("--out", help="output folder (default results/<run.name>)")
        s.add_argument(
            "--overwrite",
            action="store_true",
            help="replace results of another config in the output folder (else refused)",
        )

    s = command("simulate", help="one scenario (the paper's by default), HDF5 + Fig. 2–4")
    s.add_argument("--config", help="TOML config (default: the paper's scenario)")
    overrides(s)
    s.set_defaults(func=_cmd_simulate)

    s = command("mc", help="Monte Carlo robustness run (resumable), per-sample metrics to HDF5")
    s.add_argument("config", help="TOML config with [uncertainty] and [mc] sections")
    s.add_argument("--samples", type=_positive, help="number of samples (overrides mc.samples)")
    s.add_argument(
        "--shard",
        type=_shard,
        default=(0, 1),
        metavar="RANK/WORLD|auto",
        help="run only the chunks c with c %% WORLD == RANK; auto: from Slurm, a Kubernetes indexed "
        "Job or jax.distributed. Shards sharing one --out: the last to finish writes mc.h5 "
        "(else `mmjax assemble DIR`); each its own --out: join with `mmjax merge`",
    )
    overrides(s)
    s.set_defaults(func=_cmd_mc)

    s = command("sweep", help="gain / uncertainty sweep (grid, random, Latin hypercube), resumable, heatmaps")
    s.add_argument("config", help="TOML config with a [sweep] section (see sweeps/sweep_*.toml)")
    s.add_argument("--samples", type=_positive, help="Monte Carlo samples per design point (overrides mc.samples)")
    overrides(s)
    s.set_defaults(func=_cmd_sweep)

    s = command("tune", help="gradient tuning of c1, k, L0 (h, eta, phi) through the rollout (optax)")
    s.add_argument("config", help="TOML config with [uncertainty] and [tune] sections (see sweeps/tune_*.toml)")
    overrides(s)
    s.set_defaults(func=_cmd_tune)

    s = command("worst", help="worst case in the uncertainty box: multi-start gradient ascent (resumable)")
    s.add_argument("config", help="TOML config with [uncertainty] (and optionally [worst]; see sweeps/worst_*.toml)")
    overrides(s)
    s.set_defaults(func=_cmd_worst)

    s = command(
        "rare",
        help="rare failure probability of mc.failure: subset simulation and cross-entropy "
        "importance sampling (resumable)",
    )
    s.add_argument(
        "config",
        help="TOML config with [uncertainty] and mc.failure, and optionally [rare] (keys "
        "below), or a ready config's name (e.g. rare_paper_mass20_payload)",
    )
    overrides(s)
    s.set_defaults(func=_cmd_rare)

    s = command(
        "verify",
        help="decide P(failure) < bound by a sequential test (SPRT or Clopper–Pearson) on the Monte Carlo "
        "samples, stopping as soon as the answer is known (resumable)",
    )
    s.add_argument("config", help="TOML config with [uncertainty] (and optionally [verify]; keys below)")
    s.add_argument("--spec", help='the failure spec decided, e.g. "rms_total_late > 1e-3" (default: mc.failure)')
    s.add_argument("--bound", type=float, help="decide whether P(failure) < BOUND (default: verify.bound, 1e-3)")
    s.add_argument("--confidence", type=float, help="in (0.5, 1): α = β = 1 − confidence (default 0.99)")
    overrides(s)
    s.set_defaults(func=_cmd_verify)

    s = command("sensitivity", help="sensitivity: correlations of an mc.h5, or Sobol + gradients of a config")
    s.add_argument("source", help="mc.h5 results file, or a TOML config with [uncertainty] (and [sensitivity])")
    overrides(s)
    s.set_defaults(func=_cmd_sensitivity)

    s = command("replay", help="re-simulate one Monte Carlo sample with full trajectories")
    s.add_argument("results", help="mc.h5 results file")
    s.add_argument("--sample", type=int, required=True, help="sample index")
    s.add_argument("--variant", help="observer variant (default: the first of the run)")
    s.add_argument("--out", help="figure folder (default next to the results file)")
    s.set_defaults(func=_cmd_replay)

    s = command("merge", help="join the results files of --shard runs into one")
    s.add_argument("parts", nargs="+", help="mc.h5 files of the shards")
    s.add_argument("--out", required=True, help="merged results file (.h5; never one of the parts)")
    s.add_argument(
        "--allow-partial",
        action="store_true",
        help="write the file although some chunks are in none of the parts (it says so)",
    )
    s.set_defaults(func=_cmd_merge)

    s = command("assemble", help="write mc.h5 of a folder from the chunks its shards left (no compile)")
    s.add_argument("folder", help="the --out folder the shards of one Monte Carlo run shared")
    s.add_argument(
        "--allow-partial", action="store_true", help="write the file although some chunks are missing (it says so)"
    )
    s.set_defaults(func=_cmd_assemble)

    s = command(
        "repair",
        help="rebuild the draws that mmjax 0.1.0 stored in the wrong rows of an mc.h5, "
        "in place (the rows that were right stay bit for bit)",
    )
    s.add_argument("results", nargs="+", help="mc.h5 files")
    s.set_defaults(func=_cmd_repair)

    s = command(
        "compare",
        help="variants side by side on the same samples: P(failure) with McNemar's test, "
        "paired differences, histograms and exceedance curves",
    )
    s.add_argument("source", help="an mc.h5 (its variants), or a config with [[mc.variants]] (run first, resumable)")
    s.add_argument("other", nargs="?", help="a second mc.h5 of the same samples (then one variant of each)")
    s.add_argument(
        "--variants",
        type=lambda t: [v.strip() for v in t.split(",") if v.strip()],
        metavar="A,B,...",
        help="the variants to compare, the first the reference (default: all; with two files: the first of each)",
    )
    s.add_argument("--samples", type=_positive, help="with a config: number of samples (overrides mc.samples)")
    s.add_argument(
        "--format",
        default="html,pdf,md",
        metavar="html,pdf,md",
        help="what to write besides the figures (default: all)",
    )
    s.add_argument("--dpi", type=float, help="resolution of the PNG figures (default 130; e.g. 60 for small ones)")
    overrides(s)
    s.set_defaults(func=_cmd_compare)

    s = command(
        "report",
        help="report.html, report.pdf, figures and tables from any results file "
        f"({', '.join(k.name for k in api.KINDS.values())})",
    )
    s.add_argument("results", help="a results file (.h5)")
    s.add_argument("--out", help="output folder (default next to the results file)")
    s.add_argument(
        "--format",
        default="html,pdf,md",
        metavar="html,pdf,md",
        help="what to write besides the figures: report.html, report.pdf (and a PDF per figure), "
        "markdown tables (default: all)",
    )
    s.add_argument("--dpi", type=float, help="resolution of the PNG figures (default 130; e.g. 60 for small ones)")
    s.set_defaults(func=_cmd_report)

    s = command(
        "config",
        help="print the resolved config (every default filled in, validated) as TOML, or the config stored in a "
        "results file",
    )
    s.add_argument(
        "source",
        nargs="?",
        help="TOML config, or a results file (.h5) to take the config of its run from (default: the paper's scenario)",
    )
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="override a config value, e.g. controller.c1=8 (then validated again)",
    )
    s.set_defaults(func=_cmd_config)
    return p


def load_plugins(modules) -> None:
    """Import every ``mmjax.models`` and ``mmjax.laws`` entry point, then each ``--plugin`` module."""
    for group in ENTRY_POINT_GROUPS:
        for ep in metadata.entry_points(group=group):
            try:
                ep.load()
            except Exception as e:  # a broken third-party plugin names itself
                raise ConfigError(f"entry point {ep.name!r} ({ep.value}) of group {group}: {e}") from None
    for name in modules:
        try:
            import_plugin(name)
        except ConfigError:
            raise
        except ImportError as e:
            raise ConfigError(f"--plugin {name}: cannot import it ({e})") from None
        except Exception as e:  # a plugin that fails while importing names itself, as an entry point does
            raise ConfigError(f"--plugin {name}: failed while importing: {type(e).__name__}: {e}") from None


def import_plugin(name: str):
    """Import ``--plugin`` `name`: a file path (it names a .py file or holds a path separator) as a module
    called by its stem, else a module name, looked for on the Python path, then in the current folder."""
    if name.endswith(".py") or "/" in name or os.sep in name:
        path = os.path.abspath(name)
        if not os.path.isfile(path):
            raise ConfigError(f"--plugin {name}: no such file")
        module = os.path.splitext(os.path.basename(path))[0]
        if module in sys.modules and os.path.abspath(getattr(sys.modules[module], "__file__", "") or "") == path:
            return sys.modules[module]
        spec = importlib.util.spec_from_file_location(module, path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"--plugin {name}: not a Python module file (expected a .py file)")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            sys.modules.pop(module, None)
            raise
        return mod
    here = os.getcwd()
    if importlib.util.find_spec(name.split(".")[0]) is None and here not in sys.path:
        sys.path.append(here)  # last: the current folder never shadows an installed module
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name is not None and name.split(".")[0] == e.name.split(".")[0]:
            raise ConfigError(
                f"--plugin {name}: cannot import it (no module named {e.name!r} on the Python path or "
                f"in the current folder {here}; give a module name or a file path, e.g. "
                f"./{name}.py)"
            ) from None
        raise


def _logging(args) -> None:
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("mmjax: %(message)s"))
    log = logging.getLogger("mmjax")
    log.handlers[:] = [handler]
    log.setLevel(level)
    log.propagate = False


def parse_args(argv=None) -> argparse.Namespace:
    """The command line parsed, the global flags given before and after the command's name joined."""
    return _merge_global(build_parser().parse_args(argv))


def main(argv=None) -> int:
    api.configure()  # the CLI's process: XLA CPU flags, a device per core, float64, the compilation cache
    args = parse_args(argv)
    _logging(args)

    def fail(code: int, message: str) -> int:
        if args.debug:
            traceback.print_exc()
        print(f"mmjax: {message}", file=sys.stderr)
        return code

    try:
        load_plugins(args.plugin)
        code = args.func(args)
    except ConfigError as e:
        code = EXIT_INPUT if isinstance(e, api.ConfigFileError) else EXIT_USAGE
        return fail(code, f"config error: {e}")
    except (ConfigMismatch, FolderLocked, OutputError) as e:
        return fail(EXIT_USAGE, str(e))
    except ResultsFileError as e:
        return fail(EXIT_INPUT, str(e))
    except KeyboardInterrupt:
        return fail(EXIT_INTERRUPTED, "interrupted; finished chunks are kept, rerun the same command to resume")
    except ValueError as e:  # a refused argument (--sample, --variant, merge inputs, ...)
        return fail(EXIT_USAGE, str(e))
    except Exception as e:  # noqa: BLE001  (the run failed: one line, the traceback with --debug)
        hint = "" if args.debug else " (rerun with --debug for the traceback)"
        return fail(EXIT_RUN, f"run failed: {type(e).__name__}: {e}{hint}")
    return code or 0


if __name__ == "__main__":
    raise SystemExit(main())
