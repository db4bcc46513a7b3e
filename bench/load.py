"""The app under load: ``matchanything serve`` on 127.0.0.1 driven by concurrent sessions
for a while, with its latency per action, its memory, open files and child processes over
time. Exits 1 on any failed request, on memory that keeps growing, or on an
unclean stop (exit status, scratch left).

Each session loops over a fixed mix until the time is up, one of each per round:
- match an example pair, re-estimate (another model), change the fusion, export: the named
  API, through ``gradio_client``;
- annotate (click a landmark's two points, select its row and move it, undo both) and
  suggest (matcher suggestions, accept S1 and reject the rest, undo): the Annotate tab's own
  events, sent as its page sends them (``page_client``), in the same pair, left empty;
- tracks: start a short job (8 frames panned across an example image, SIFT), cancel it
  after about a second, and wait for its end (cancelled, or done when it was quicker).

    python bench/load.py [--sessions 4] [--seconds 60] [--matcher sift]
                         [--suggest-matcher eloftr-tiny]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
import zipfile
from collections import Counter, defaultdict
from pathlib import Path

import cv2
from page_client import PageClient
from process_stats import Sampler

from matchers.registry import DEFAULT_MATCHER

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "assets" / "examples"
REQUEST_TIMEOUT_S = 300  # one request at most
MODELS = ("homography", "similarity", "affine")
FUSION_MODES = ("checkerboard", "difference", "false_colour", "edges", "blend")
RELEASE_WAIT_S = 60  # the server notices a closed session (about 12 s), frees it 30 s later
CANCEL_AFTER_S = 1.0  # a tracks job runs this long before its Cancel
# The Tracks tab's inputs after the upload: matcher, interval, next frames, merge window,
# max frames (0: all), min gap, co-visible tracks, min motion (px).
TRACKS_OPTIONS = (1, 3, 7, 0, 2, 30, 10.0)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start_server(port: int, folder: Path, concurrency: int) -> subprocess.Popen:
    env = {**os.environ, "TMPDIR": str(folder / "tmp"), "GRADIO_ANALYTICS_ENABLED": "False"}
    env.pop("GRADIO_TEMP_DIR", None)
    (folder / "tmp").mkdir()
    command = [sys.executable, "-m", "app.cli", "serve", "--port", str(port)]
    command += ["--db", str(folder / "gt.sqlite"), "--concurrency", str(concurrency)]
    server = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"the server exited at start ({server.returncode})")
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)
            return server
        except OSError:
            time.sleep(0.5)
    server.kill()
    raise SystemExit("the server did not answer within 120 s")


def panning_clip(image: Path, target: Path, frames: int = 8) -> Path:
    """A short video, as a zip of frames: a 320x240 window panned 8 px a frame over ``image``."""
    picture = cv2.imread(str(image))
    with zipfile.ZipFile(target, "w") as archive:
        for k in range(frames):
            window = picture[20 + 2 * k : 260 + 2 * k, 20 + 8 * k : 340 + 8 * k]
            archive.writestr(f"frame_{k:03d}.png", cv2.imencode(".png", window)[1].tobytes())
    return target


class Session:
    """One person's browser session: the named API through its client, the Annotate tab
    through the page's own events (a second browser session), one example pair for both."""

    def __init__(self, url: str, index: int, pairs: list[dict], clip: Path, args):
        from gradio_client import Client, handle_file

        self.client = Client(url, verbose=False, download_files=False, analytics_enabled=False)
        pair = pairs[index % len(pairs)]
        paths = [EXAMPLES / pair[key] for key in ("image0", "image1")]
        self.files = [handle_file(str(path)) for path in paths]
        self.clip = handle_file(str(clip))
        self.matcher, self.suggest_matcher, self.calls = args.matcher, args.suggest_matcher, 0
        self.page = PageClient(url, timeout=REQUEST_TIMEOUT_S)
        self.open_pair(index, paths)

    def open_pair(self, index: int, paths: list[Path]) -> None:
        page = self.page
        page.set("annotator", f"load-{index}")
        page.set("project", f"load-{index}")
        page.trigger("open_project", "click")
        for which, path in enumerate(paths):
            page.set(f"annotate_file{which}", page.upload(path))
        page.trigger("add_pair", "click")
        page.set("suggest_matcher", self.suggest_matcher)

    def close(self) -> None:
        self.client.close()
        self.page.close()

    def actions(self):
        return (
            ("match", self.match),
            ("reestimate", self.reestimate),
            ("fusion", self.fusion),
            ("export", self.export),
            ("annotate", self.annotate),
            ("suggest", self.suggest),
            ("tracks", self.tracks),
        )

    def call(self, **arguments):
        return self.client.submit(**arguments).result(timeout=REQUEST_TIMEOUT_S)

    def match(self):
        image0, image1 = self.files
        self.call(image0=image0, image1=image1, matcher=self.matcher, api_name="/match")

    def reestimate(self):
        self.calls += 1
        self.call(model=MODELS[self.calls % len(MODELS)], api_name="/reestimate")

    def fusion(self):
        mode = FUSION_MODES[self.calls % len(FUSION_MODES)]
        self.call(fusion_mode=mode, api_name="/fusion")

    def export(self):
        self.call(api_name="/export")

    def click(self, which: int, u: float, v: float) -> str:
        self.page.trigger(f"view{which}", "select", {"index": [u, v], "value": None})
        return self.page.value("annotate_status")

    def annotate(self):
        """Two clicks place a landmark, its row and a click move it, two undos take both
        back: the pair is empty again."""
        page, steps = self.page, []
        steps += [self.click(0, 40, 50), self.click(1, 44, 52)]
        page.trigger("qa_table", "select", {"index": [0, 0], "value": None})
        steps.append(self.click(0, 46, 55))
        for _ in range(2):
            page.trigger("undo", "click")
            steps.append(page.value("annotate_status"))
        expected = ["Point in image 0", "Added landmark 1.", "Moved landmark 1", "Undid", "Undid"]
        if any(not step.startswith(start) for step, start in zip(steps, expected, strict=True)):
            raise RuntimeError(f"annotate went: {steps}")

    def suggest(self):
        """Suggestions from the matcher, S1 accepted and the rest rejected, then undone."""
        page = self.page
        page.trigger("suggest", "click")
        suggested = page.value("annotate_status")
        if suggested.startswith("No suggestions"):  # the matcher kept nothing on this pair
            return "none"
        if "suggestions from" not in suggested:
            raise RuntimeError(f"suggest: {suggested}")
        page.set("picks", ["S1"])
        page.trigger("accept_picked", "click")
        accepted = page.value("annotate_status")
        page.trigger("undo", "click")
        if not accepted.startswith("Added 1 suggestions as landmarks (1 now)"):
            raise RuntimeError(f"accept: {accepted}")
        return "accepted"

    def tracks(self):
        """A short tracks job started, cancelled after a second, and waited for."""
        job = self.client.submit(self.clip, self.matcher, *TRACKS_OPTIONS, api_name="/tracks")
        time.sleep(CANCEL_AFTER_S)
        self.call(api_name="/tracks_cancel")
        summary = job.result(timeout=REQUEST_TIMEOUT_S)[0]
        if summary.startswith("**Cancelled**"):
            return "cancelled"
        if "tracks" not in summary:
            raise RuntimeError(f"tracks: {summary}")
        return "done first"


def drive(session: Session, deadline: float, latencies, outcomes, errors, lock) -> None:
    while time.monotonic() < deadline:
        for name, action in session.actions():
            if time.monotonic() >= deadline:
                return
            start = time.perf_counter()
            try:
                outcome = action()
            except Exception as error:  # noqa: BLE001 - every failure is counted and shown
                outcome = None
                with lock:
                    errors.append(f"{name}: {type(error).__name__}: {error}")
            with lock:
                latencies[name].append(time.perf_counter() - start)
                if outcome:
                    outcomes[name][outcome] += 1


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def stop_server(server: subprocess.Popen, tmp: Path) -> list[str]:
    """SIGTERM; what went wrong (exit status, leftover scratch)."""
    server.send_signal(signal.SIGTERM)
    try:
        status = server.wait(timeout=60)
    except subprocess.TimeoutExpired:
        server.kill()
        return ["the server did not stop within 60 s of SIGTERM"]
    problems = [] if status == 0 else [f"the server exited with {status}"]
    left = sorted(p.name for p in tmp.iterdir())
    return problems + ([f"left in TMPDIR: {left}"] if left else [])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=60)
    parser.add_argument("--matcher", default="sift", help="for match and tracks")
    parser.add_argument(
        "--suggest-matcher", default=DEFAULT_MATCHER, help="for suggest (the tab's default)"
    )
    parser.add_argument("--concurrency", type=int, default=2, help="the server's --concurrency")
    parser.add_argument(
        "--max-growth-mb", type=float, default=100, help="RSS growth over the second half"
    )
    args = parser.parse_args()
    pairs = json.loads((EXAMPLES / "pairs.json").read_text())
    with tempfile.TemporaryDirectory(prefix="load-bench-") as folder:
        folder = Path(folder)
        port = free_port()
        server = start_server(port, folder, args.concurrency)
        sampler = Sampler(server.pid).start()
        url = f"http://127.0.0.1:{port}/"
        clip = panning_clip(EXAMPLES / pairs[0]["image1"], folder / "clip.zip")
        sessions = [Session(url, i, pairs, clip, args) for i in range(args.sessions)]
        for _, action in sessions[0].actions():  # warm-up: models loaded, caches filled
            action()
        sampler.mark("after warm-up")
        latencies, errors, lock = defaultdict(list), [], threading.Lock()
        outcomes = defaultdict(Counter)
        begin = time.monotonic()
        deadline = begin + args.seconds
        threads = [
            threading.Thread(target=drive, args=(s, deadline, latencies, outcomes, errors, lock))
            for s in sessions
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        end = time.monotonic()
        sampler.mark("end")
        for session in sessions:
            session.close()
        time.sleep(RELEASE_WAIT_S)
        sampler.mark("after sessions closed")
        sampler.stop()
        problems = stop_server(server, folder / "tmp")

    report(args, latencies, outcomes, errors, sampler, begin, end)
    middle = (begin + end) / 2
    first, second = sampler.between(begin, middle), sampler.between(middle, end)
    growth = statistics.median(s[1] for s in second) - statistics.median(s[1] for s in first)
    growth /= 1024**2
    print(f"RSS growth, median of the second half over the first: {growth:+.0f} MiB")
    if growth > args.max_growth_mb:
        problems.append(f"memory grows: {growth:.0f} MiB > {args.max_growth_mb:.0f} MiB")
    for problem in [*errors[:20], *problems]:
        print(f"FAIL {problem}")
    return 1 if errors or problems else 0


def report(args, latencies, outcomes, errors, sampler, begin, end) -> None:
    total = sum(len(v) for v in latencies.values())
    print(
        f"{args.sessions} sessions for {end - begin:.0f} s, matcher {args.matcher} "
        f"(suggest {args.suggest_matcher}), "
        f"server --concurrency {args.concurrency}; load average "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(f"requests {total}, errors {len(errors)}")
    print(f"{'action':<12}{'n':>6}{'p50 s':>9}{'p95 s':>9}{'max s':>9}")
    for name, values in latencies.items():
        print(
            f"{name:<12}{len(values):>6}{percentile(values, 0.5):>9.2f}"
            f"{percentile(values, 0.95):>9.2f}{max(values):>9.2f}"
        )
    for name, counts in outcomes.items():
        print(f"{name}: " + ", ".join(f"{what} {n}" for what, n in counts.items()))
    peak = sampler.peak()
    rows = [*sampler.marks.items()][:2] + [("peak", peak)] + [*sampler.marks.items()][2:]
    print("server " + ", ".join(f"{n}: {r / 1024**2:.0f} MiB / {f} fds" for n, (r, f) in rows))
    print(
        "its child processes (viewers) "
        + ", ".join(
            f"{n}: {c.live} ({c.rss / 1024**2:.0f} MiB), {c.zombies} unreaped"
            for n, c in sampler.children.items()
        )
    )


if __name__ == "__main__":
    sys.exit(main())
