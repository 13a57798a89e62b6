"""The `fflogo` command line: each sub-command lives in the module of the stage it drives."""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

# sub-command name -> module exposing `add_arguments(parser)` and `run(args) -> int`
COMMANDS: dict[str, str] = {
    "simulate": "fflogo_core.sim.cli",
    "register": "fflogo_core.register_cli",
    "bench": "fflogo_core.bench.cli",
    "train": "fflogo_core.nn.cli",
    "replay": "fflogo_ros.replay_cli",
    "fuzz": "fflogo_ros.fuzz_cli",
}


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser from every sub-command module that is installed."""
    parser = argparse.ArgumentParser(prog="fflogo", description="FF-LOGO cross-modality registration and localization")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # sub-command not built yet
            raise
        p = sub.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else None)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `fflogo` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args) or 0)
    except (FileNotFoundError, ValueError) as exc:
        logging.getLogger("fflogo").error("%s", exc)
        return 1


if __name__ == "__main__":
    sys.exit(main())
