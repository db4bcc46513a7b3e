"""``matchanything convert-checkpoint``: rewrite a checkpoint as safetensors."""

from __future__ import annotations

from pathlib import Path


def add_parser(commands) -> None:
    convert = commands.add_parser(
        "convert-checkpoint", help="rewrite a checkpoint as safetensors (tensors only)"
    )
    convert.add_argument("source", type=Path)
    convert.add_argument("target", type=Path, help="output .safetensors file")
    convert.add_argument(
        "--trust-pickle",
        action="store_true",
        help="unpickle a source that holds Python objects (only if you trust it)",
    )
    convert.set_defaults(run=run)


def run(args) -> int:
    from matchers.weights import convert_checkpoint

    count = convert_checkpoint(args.source, args.target, trust_pickle=args.trust_pickle)
    print(f"wrote {count} tensors to {args.target}")
    return 0
