"""``matchanything project``: annotation projects (import ground truth, export, list)."""

from __future__ import annotations

from pathlib import Path

from annotate.project import EXPORT_FORMATS
from annotate.store import DEFAULT_DATABASE


def add_parser(commands) -> None:
    project = commands.add_parser(
        "project", help="annotation projects: import ground truth, export landmarks, list"
    )
    project.add_argument("--db", type=Path, default=DEFAULT_DATABASE, help="annotation database")
    actions = project.add_subparsers(dest="action", required=True)
    actions.add_parser("list", help="projects, pairs and landmark counts")
    samples = actions.add_parser("import-samples", help="BIRL and WxBS of the shared data")
    samples.add_argument("data_dir", type=Path, help="the shared data folder (../shared/data)")
    anhir = actions.add_parser("import-anhir", help="an ANHIR pair table with its landmarks")
    anhir.add_argument("table", type=Path)
    anhir.add_argument("--name", required=True, help="project to import into")
    wxbs = actions.add_parser("import-wxbs", help="WxBS scenes (01.*, 02.*, corrs.txt)")
    wxbs.add_argument("folder", type=Path)
    wxbs.add_argument("--name", required=True, help="project to import into")
    export = actions.add_parser("export", help="write every pair's landmarks")
    export.add_argument("name", help="project")
    export.add_argument("--format", choices=EXPORT_FORMATS, default="anhir")
    export.add_argument("--out", type=Path, required=True, help="output folder")
    project.set_defaults(run=run)


def run(args) -> int:
    from annotate import project
    from annotate.store import LandmarkStore

    with LandmarkStore(args.db) as store:
        if args.action == "import-samples":
            counts = project.import_samples(store, args.data_dir)
            print(", ".join(f"{name}: {n} pairs" for name, n in counts.items()))
        elif args.action == "import-anhir":
            print(f"{len(project.import_anhir_table(store, args.name, args.table))} pairs")
        elif args.action == "import-wxbs":
            print(f"{len(project.import_wxbs(store, args.name, args.folder))} pairs")
        elif args.action == "export":
            written = [
                path
                for pair in store.pairs(args.name)
                for path in project.export_pair(store, pair.id, args.out, args.format)
            ]
            print(f"wrote {len(written)} files to {args.out}")
        else:
            for name in store.projects():
                pairs = store.pairs(name)
                print(f"{name}: {len(pairs)} pairs")
                for pair in pairs:
                    print(f"  {pair.name}: {len(store.landmarks(pair.id))} landmarks")
    return 0
