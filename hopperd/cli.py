"""The `hopperd` command line: one parser, one sub-command per job."""

from __future__ import annotations

import argparse
import sys

from hopperd import config as cfgmod

EXIT_CONFIG = 2


def _cmd_config_show(args) -> int:
    cfg = cfgmod.load(args.file)
    sys.stdout.write(cfgmod.dump_yaml(cfg))
    return 0


def _cmd_config_check(args) -> int:
    cfgmod.load(args.file)
    print(f"{args.file}: ok")
    return 0


def _cmd_bench(args) -> int:
    """`hopperd bench NAME [ARGS]` runs `hopperd.bench_NAME.main(ARGS)`; each ends by printing one JSON line."""
    import importlib

    try:
        mod = importlib.import_module(f"hopperd.bench_{args.name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"hopperd.bench_{args.name}":
            raise
        print(f"hopperd: no benchmark named {args.name!r}", file=sys.stderr)
        return 2
    return mod.main(args.args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hopperd", description="MARCO Hopper II control daemon and tools")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    pc = sub.add_parser("config", help="show or check a configuration file")
    csub = pc.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = csub.add_parser("show", help="print the effective configuration (defaults merged with FILE) as YAML")
    show.add_argument("file", nargs="?", help="YAML file with the keys to change (default: the shipped defaults)")
    show.set_defaults(func=_cmd_config_show)
    check = csub.add_parser("check", help="validate FILE; exit non-zero and list every problem if it is invalid")
    check.add_argument("file", help="YAML configuration file")
    check.set_defaults(func=_cmd_config_check)

    pb = sub.add_parser("bench", help="run a benchmark; it ends by printing one JSON line of its figures")
    pb.add_argument("name", help="control, sim, loop, ...")
    pb.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's own options (see hopperd bench NAME -h)")
    pb.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except cfgmod.ConfigError as exc:
        print(f"hopperd: invalid configuration {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
