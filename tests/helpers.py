"""Test helpers: synthetic images and pairs, an offline browser page."""

import contextlib
import json
from pathlib import Path

import cv2
import numpy as np

# A small ELoFTR for training tests: seconds per run, the full code path.
TINY_MODEL = {
    "block_dims": [8, 16, 32],
    "stage_blocks": [1, 1, 1, 1],
    "d_model": 32,
    "nhead": 2,
    "layers": ["self", "cross"],
    "npe": [64, 64, 64, 64],
}


def tiny_train_config(folder: Path, steps: int, run: dict, name: str = "tiny.json") -> Path:
    """A training config of TINY_MODEL on three noise images (written under ``folder``,
    kept when already there) at 64 px crops, with ``run`` as its run section."""
    images = folder / "data" / "images"
    images.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for k in range(3):
        noise = rng.random((10, 12, 3)).astype(np.float32)
        picture = cv2.resize(noise, (120, 100), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(images / f"{k}.png"), (np.clip(picture, 0, 1) * 255).astype(np.uint8))
    config = {
        "model": TINY_MODEL,
        "data": {"root": str(folder / "data"), "crop": 64, "weights": {"homography": 1.0}},
        "stimulus": {"probability": 0.5},
        "optim": {"steps": steps, "batch_size": 2, "warmup_steps": 2, "max_fine_matches": 16},
        "run": run,
    }
    path = folder / name
    path.write_text(json.dumps(config))
    return path


def textured_image(height: int = 240, width: int = 320, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 RGB with blobs, lines and corners at several scales."""
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3), np.uint8)
    for _ in range(60):
        colour = tuple(int(c) for c in rng.integers(40, 255, 3))
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        if rng.random() < 0.5:
            cv2.circle(image, centre, int(rng.integers(3, 25)), colour, -1)
        else:
            corner = (
                centre[0] + int(rng.integers(-40, 40)),
                centre[1] + int(rng.integers(-40, 40)),
            )
            cv2.rectangle(image, centre, corner, colour, -1)
    noise = rng.normal(0, 12, image.shape)
    return np.clip(cv2.GaussianBlur(image, (3, 3), 0) + noise, 0, 255).astype(np.uint8)


def write_pair(folder, width: int = 640, height: int = 480, seed: int = 5, dtype=np.uint8):
    """A textured image and its copy under a known similarity, saved as PNG (uint8) or
    TIFF (uint16); returns (path0, path1, H_0to1)."""
    import tifffile
    from PIL import Image

    from matchers.geometry import warp_image

    angle = np.radians(8.0)
    H = np.array(
        [
            [0.95 * np.cos(angle), -0.95 * np.sin(angle), 30.0],
            [0.95 * np.sin(angle), 0.95 * np.cos(angle), 10.0],
            [0, 0, 1],
        ]
    )
    image0 = textured_image(height, width, seed)
    image1 = warp_image(image0, H, (width, height))
    paths = []
    for index, image in enumerate((image0, image1)):
        if dtype == np.uint16:
            path = folder / f"pair{seed}_{index}.tif"
            tifffile.imwrite(path, image[..., 0].astype(np.uint16) * 64 + 3000)
        else:
            path = folder / f"pair{seed}_{index}.png"
            Image.fromarray(image).save(path)
        paths.append(path)
    return paths[0], paths[1], H


SCREENSHOTS = Path(__file__).resolve().parents[1] / "out" / "screenshots"
CHROMIUM = Path("/usr/bin/chromium")
_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
]
_LOCAL = (
    "http://127.0.0.1",
    "http://localhost",
    "ws://127.0.0.1",
    "ws://localhost",
    "data:",
    "blob:",
)


@contextlib.contextmanager
def offline_page(width: int = 1500, height: int = 1400):
    """(page, outside): Debian's Chromium headless with every non-local request aborted and
    recorded in ``outside``; skips the test when Chromium is not installed."""
    import pytest
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    outside: list[str] = []

    def route(request_route):
        if request_route.request.url.startswith(_LOCAL):
            request_route.continue_()
        else:
            outside.append(request_route.request.url)
            request_route.abort()

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=_FLAGS)
        page = browser.new_page(viewport={"width": width, "height": height}, accept_downloads=True)
        page.route("**/*", route)
        try:
            yield page, outside
        finally:
            browser.close()


def replace_upload(page, which: str, path) -> None:
    """Clear the Match tab's image ``which`` and upload ``path`` once the app has seen the
    clearing (its preview is gone), so the two change events never overlap."""
    page.locator(f"#file{which} button[aria-label='Clear']").click()
    page.locator(f"#preview{which} img").first.wait_for(state="detached", timeout=60_000)
    page.locator(f"#file{which} input[type=file]").set_input_files(str(path))
