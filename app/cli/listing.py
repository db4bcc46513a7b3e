"""``matchanything list``: the registered matchers and their options."""

from __future__ import annotations

import json

from matchers.registry import REGISTRY, markdown_table


def add_parser(commands) -> None:
    listing = commands.add_parser("list", help="list the registered matchers and their options")
    listing.add_argument("--markdown", action="store_true", help="print the docs table")
    listing.set_defaults(run=run)


def run(args) -> int:
    if args.markdown:
        print(markdown_table())
        return 0
    for info in REGISTRY.values():
        print(f"{info.name}: {info.display_name} ({info.kind}) - {info.description}")
        if info.needs_weights:
            missing = info.missing_weights()
            print(f"    weights: {'MISSING - ' + missing if missing else 'found'}")
        print(f"    options: {json.dumps(info.default_conf())}")
    return 0
