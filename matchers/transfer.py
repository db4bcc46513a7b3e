"""The transfers behind ``hub.download``: a hub file through ``huggingface_hub`` and a plain
URL through its resumable ``http_get``, both into a staging folder and reporting progress."""

from __future__ import annotations

import os
from pathlib import Path

from .base import Progress
from .weight_sources import WeightFile


def _progress_bar(progress: Progress | None, label: str):
    """A tqdm class for huggingface_hub that also tells ``progress`` the fraction done."""
    from huggingface_hub.utils import tqdm

    class Reporting(tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.bytes_total = kwargs.get("total")
            self.bytes_done = kwargs.get("initial") or 0

        def update(self, n=1):
            self.bytes_done += n or 0
            if progress is not None and self.bytes_total:
                progress(min(self.bytes_done / self.bytes_total, 1.0), f"downloading {label}")
            return super().update(n)

    return Reporting


def _endpoint() -> str | None:
    """``$HF_ENDPOINT`` as set now (huggingface_hub reads it once, at import)."""
    return os.environ.get("HF_ENDPOINT") or None


def fetch_hub(
    entry: WeightFile, staging: Path, progress: Progress | None
) -> tuple[Path, str | None]:
    """Download ``entry`` from the hub into ``staging`` (an interrupted transfer resumes from
    huggingface_hub's ``.incomplete`` file there). Returns the path and the sha256 the hub
    publishes for it (the ETag of a large file), or None when it publishes none."""
    from huggingface_hub import get_hf_file_metadata, hf_hub_download, hf_hub_url

    url = hf_hub_url(entry.repo_id, entry.filename, revision=entry.revision, endpoint=_endpoint())
    metadata = get_hf_file_metadata(url, endpoint=_endpoint())
    path = hf_hub_download(
        entry.repo_id,
        entry.filename,
        revision=metadata.commit_hash or entry.revision,
        local_dir=staging,
        endpoint=_endpoint(),
        tqdm_class=_progress_bar(progress, entry.name),
    )
    etag = (metadata.etag or "").lower()
    is_sha256 = len(etag) == 64 and all(c in "0123456789abcdef" for c in etag)
    return Path(path), etag if is_sha256 else None


def fetch_url(entry: WeightFile, staging: Path, progress: Progress | None) -> Path:
    """Download ``entry.url`` into ``staging``, appending to a part left by an earlier try."""
    from huggingface_hub.file_download import http_get

    part = staging / (entry.target + ".part")
    with part.open("ab") as handle:
        http_get(
            str(entry.url),
            handle,
            resume_size=handle.tell(),
            displayed_filename=entry.target,
            tqdm_class=_progress_bar(progress, entry.name),
        )
    return part
