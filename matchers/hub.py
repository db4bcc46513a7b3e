"""Downloading checkpoints on request: from the Hugging Face hub with ``huggingface_hub``, or
from a plain URL, resumable, with progress. A file counts as installed only once it loads
strictly into its model; its sha256 is then recorded in ``weights.json`` next to it, so
``verify`` can recheck it later. Nothing here runs unless a user asks for a download.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from .base import Progress
from .weight_sources import WeightFile, get_source, sources_for
from .weights import WeightsError, cache_folder

MANIFEST = "weights.json"  # in the cache folder: {target file: {sha256, size, source}}
STAGING = ".downloads"  # in the cache folder: transfers in progress, resumed by a new call


@dataclass(frozen=True)
class FileStatus:
    """What the cache folder holds for one ``WeightFile``: ``state`` is "installed"
    (recorded and of the recorded size), "changed" (its size differs from the record),
    "unverified" (present, not downloaded here) or "missing"."""

    entry: WeightFile
    path: Path
    state: str
    size: int | None


def manifest_path() -> Path:
    return cache_folder() / MANIFEST


def read_manifest() -> dict[str, dict]:
    try:
        return json.loads(manifest_path().read_text())["files"]
    except (OSError, ValueError, KeyError):
        return {}


def _record(target: str, entry: dict | None) -> None:
    files = read_manifest()
    if entry is None:
        files.pop(target, None)
    else:
        files[target] = entry
    path = manifest_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".tmp")
    partial.write_text(json.dumps({"version": 1, "files": files}, indent=2, sort_keys=True))
    os.replace(partial, path)


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def status(entry: WeightFile) -> FileStatus:
    """The state of one file (no hashing: ``verify`` does that)."""
    path = cache_folder() / entry.target
    if not path.is_file():
        return FileStatus(entry, path, "missing", None)
    size = path.stat().st_size
    record = read_manifest().get(entry.target)
    if record is None:
        return FileStatus(entry, path, "unverified", size)
    return FileStatus(entry, path, "installed" if record["size"] == size else "changed", size)


def manual_route(entry: WeightFile) -> str:
    """Where to put which file by hand."""
    return (
        f"download {entry.source} yourself and put it at {cache_folder() / entry.target} "
        f"(or as {entry.official} in that folder)"
    )


def _offline() -> bool:
    from huggingface_hub import constants

    flag = os.environ.get("HF_HUB_OFFLINE", "").strip().lower()
    return flag in ("1", "true", "yes", "on") or bool(constants.HF_HUB_OFFLINE)


def download(name: str, progress: Progress | None = None) -> Path:
    """Fetch the file ``name`` of ``SOURCES`` into the cache folder, load it strictly, record
    its sha256 and return its path. A transfer that breaks off resumes on the next call;
    a file that does not load (corrupt, truncated, another model) is removed. Every failure
    is a WeightsError that says what to do."""
    entry = get_source(name)
    if _offline():
        raise WeightsError(f"offline (HF_HUB_OFFLINE is set): {manual_route(entry)}.")
    staging = cache_folder() / STAGING / entry.name
    staging.mkdir(parents=True, exist_ok=True)
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError
    from huggingface_hub.utils import httpx

    from .transfer import fetch_hub, fetch_url

    try:
        if entry.repo_id:
            fetched, sha256 = fetch_hub(entry, staging, progress)
        else:
            fetched, sha256 = fetch_url(entry, staging, progress), None
    except (LocalEntryNotFoundError, ConnectionError, httpx.TransportError) as error:
        raise WeightsError(
            f"cannot reach {entry.source} ({type(error).__name__}); the part already "
            f"downloaded is kept and resumed next time. Offline: {manual_route(entry)}."
        ) from error
    except HfHubHTTPError as error:
        raise WeightsError(f"{entry.source} refused the download: {error}") from error
    except OSError as error:  # e.g. huggingface_hub's size consistency check
        shutil.rmtree(staging, ignore_errors=True)
        raise WeightsError(f"{entry.name}: the transfer was incomplete ({error}).") from error
    return _install(entry, fetched, sha256, staging)


def _install(entry: WeightFile, fetched: Path, expected: str | None, staging: Path) -> Path:
    """Check ``fetched`` (its sha256 against the server's, then a strict load) and move it
    into place; a refused file is removed with its staging folder."""
    digest = sha256_of(fetched)
    try:
        if expected and digest != expected:
            raise WeightsError(
                f"its sha256 {digest[:12]}... differs from the published {expected[:12]}..."
            )
        entry.check(fetched)
    except WeightsError as error:
        shutil.rmtree(staging, ignore_errors=True)
        raise WeightsError(
            f"refused the download of {entry.name} from {entry.source} and removed it: {error}"
        ) from error
    target = cache_folder() / entry.target
    os.replace(fetched, target)
    shutil.rmtree(staging, ignore_errors=True)
    _record(entry.target, {"sha256": digest, "size": target.stat().st_size, "source": entry.source})
    return target


def verify(entry: WeightFile) -> str:
    """Recheck one file: a recorded one by its sha256, an unrecorded one by loading it
    strictly (then it is recorded). Returns the verdict in words; a mismatch is removed
    from the record (the file stays, for the user to inspect or delete)."""
    state = status(entry)
    if state.state == "missing":
        return "missing"
    record = read_manifest().get(entry.target)
    digest = sha256_of(state.path)
    if record is not None:
        if record["sha256"] == digest:
            return "ok (sha256 matches the record)"
        _record(entry.target, None)
        return f"CHANGED since it was downloaded (sha256 {digest[:12]}...); download it again"
    try:
        entry.check(state.path)
    except WeightsError as error:
        return f"does not load: {error}"
    _record(entry.target, {"sha256": digest, "size": state.size, "source": "placed by hand"})
    return "ok (loads strictly; sha256 recorded)"


def weight_status(matcher: str) -> str:
    """One line per file a matcher needs, for the app: where the loader finds it, or that
    it is missing and how to get it. Empty for matchers without weights."""
    from .registry import get_info

    info = get_info(matcher)
    if not info.needs_weights:
        return ""
    missing = info.missing_weights()
    entries = sources_for(matcher)
    lines = []
    for official in dict.fromkeys(entry.official for entry in entries):
        found = [status(e) for e in entries if e.official == official]
        installed = [s for s in found if s.state != "missing"]
        if installed:
            lines.append(f"{official}: {installed[0].state} ({installed[0].path.name})")
        elif missing and official in missing:
            lines.append(f"{official}: missing (download `{found[0].entry.name}`)")
        else:
            lines.append(f"{official}: found")
    return "; ".join(lines)


def lacking(matcher: str) -> list[WeightFile]:
    """The first source of each file ``matcher`` needs and the cache folder lacks."""
    chosen: dict[str, WeightFile] = {}
    held = set()
    for entry in sources_for(matcher):
        chosen.setdefault(entry.official, entry)
        if status(entry).state != "missing":
            held.add(entry.official)
    return [entry for official, entry in chosen.items() if official not in held]


def download_matcher(matcher: str, progress: Progress | None = None) -> list[Path]:
    """Download every file ``matcher`` still lacks, each from its first source."""
    return [download(entry.name, progress) for entry in lacking(matcher)]
