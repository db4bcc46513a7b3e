"""``matchanything weights``: list, check, download and verify the checkpoints of the
matchers that need them."""

from __future__ import annotations

from matchers.weight_sources import SOURCES


def add_parser(commands) -> None:
    weights = commands.add_parser(
        "weights", help="list, download and verify the checkpoints of the large matchers"
    )
    actions = weights.add_subparsers(dest="action", required=True)
    actions.add_parser("list", help="every downloadable file: source, size, status")
    actions.add_parser("status", help="what each matcher that needs weights finds")
    download = actions.add_parser("download", help="download files into the cache folder")
    download.add_argument("names", nargs="+", choices=[e.name for e in SOURCES], metavar="NAME")
    actions.add_parser("verify", help="recheck the files in the cache folder (sha256, strict load)")
    weights.set_defaults(run=run)


def _size(size: int | None, exact: bool) -> str:
    if size is None:
        return "size unknown"
    text = f"{size / 1e9:.2f} GB" if size >= 1e9 else f"{size / 1e6:.1f} MB"
    return text if exact else f"about {text}"


def run(args) -> int:
    from matchers import hub
    from matchers.weights import cache_folder

    if args.action == "list":
        print(f"cache folder: {cache_folder()}")
        for entry in SOURCES:
            state = hub.status(entry)
            size = _size(state.size, True) if state.size is not None else _size(entry.size, False)
            print(f"{entry.name}: {entry.target} for {entry.matcher} - {entry.note}")
            print(f"    source: {entry.source}; {size}; {state.state}")
    elif args.action == "status":
        from matchers.registry import REGISTRY

        for info in REGISTRY.values():
            if info.needs_weights:
                print(f"{info.name}: {hub.weight_status(info.name)}")
    elif args.action == "download":
        for name in args.names:  # huggingface_hub draws the byte progress bar on stderr
            path = hub.download(name)
            print(f"{name}: installed {path} (loads strictly; sha256 recorded)")
    else:
        for entry in SOURCES:
            print(f"{entry.name} ({entry.target}): {hub.verify(entry)}")
    return 0
