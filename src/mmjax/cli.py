"""Command line: `mmjax simulate | mc | sweep | tune | replay | merge | report`.

The CLI only parses arguments and calls library functions.
"""

from __future__ import annotations

import argparse
import sys

from .config import ConfigError, apply_overrides, load_config


def _raw_config(args) -> dict:
    raw = load_config(args.config) if getattr(args, "config", None) else {}
    return apply_overrides(raw, getattr(args, "set", None))


def _cmd_simulate(args):
    from .config import validate
    from .simulate import simulate

    cfg = validate(_raw_config(args))  # refuse bad input before anything compiles
    res = simulate(cfg, out_dir=args.out)
    print(res.summary())
    print(f"results: {res.path}")
    for p in res.figures:
        print(f"figure:  {p}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mmjax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="one scenario (the paper's by default), HDF5 + Fig. 2–4")
    s.add_argument("--config", help="TOML config (default: the paper's scenario)")
    s.add_argument("--out", help="output folder (default results/<run.name>)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a config value, e.g. controller.c1=8 or observer=none")  # fmt: skip
    s.set_defaults(func=_cmd_simulate)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except ConfigError as e:
        print(f"mmjax: config error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
