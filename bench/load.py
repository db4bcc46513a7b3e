"""The app under load: ``matchanything serve`` on 127.0.0.1 driven by concurrent
gradio_client sessions for a while, with its latency per action and its memory and open
files over time. Exits 1 on any failed request, on memory that keeps growing, or on an
unclean stop (exit status, scratch left).

Each session loops over a fixed mix until the time is up, one of each per round: match an
example pair, re-estimate (another model), change the fusion, export, and annotate (add a
landmark, move it, undo both). The annotate tab's endpoints are the page's own (clicks),
not API endpoints, so landmarks are written through the store into the server's database,
as a second annotator's process does.

    python bench/load.py [--sessions 4] [--seconds 60] [--matcher sift]
"""

from __future__ import annotations

import argparse
import hashlib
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
from collections import defaultdict
from pathlib import Path

from process_stats import Sampler

from annotate.store import LandmarkStore

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "assets" / "examples"
REQUEST_TIMEOUT_S = 300  # one request at most
MODELS = ("homography", "similarity", "affine")
FUSION_MODES = ("checkerboard", "difference", "false_colour", "edges", "blend")
RELEASE_WAIT_S = 60  # the server notices a closed session (about 12 s), frees it 30 s later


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


class Session:
    """One browser-like session: its client, its example pair and its landmark pair."""

    def __init__(self, url: str, index: int, pairs: list[dict], database: Path, matcher: str):
        from gradio_client import Client, handle_file

        self.client = Client(url, verbose=False, download_files=False, analytics_enabled=False)
        pair = pairs[index % len(pairs)]
        self.files = [handle_file(str(EXAMPLES / pair[key])) for key in ("image0", "image1")]
        self.matcher, self.index, self.database = matcher, index, database
        digests = [hashlib.sha256(f"load-{index}-{i}".encode()).hexdigest() for i in (0, 1)]
        with LandmarkStore(database) as store:
            images = [store.image(digest, 100, 100) for digest in digests]
            self.pair_id = store.add_pair("load", f"session-{index}", *images)
        self.calls = 0

    def actions(self):
        return (
            ("match", self.match),
            ("reestimate", self.reestimate),
            ("fusion", self.fusion),
            ("export", lambda: self.call(api_name="/export")),
            ("annotate", self.annotate),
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

    def annotate(self):
        """Add a landmark, move it, undo both: the pair is empty again."""
        annotator = f"load-{self.index}"
        with LandmarkStore(self.database) as store:  # a connection per thread, as per annotator
            landmark = store.add(self.pair_id, 10, 20, 30, 40, annotator)
            store.move(landmark, 12, 21, 33, 41, annotator)
            undone = store.undo(self.pair_id) and store.undo(self.pair_id)
            if not undone or store.landmarks(self.pair_id):
                raise RuntimeError(f"undo left landmark {landmark}")


def drive(session: Session, deadline: float, latencies, errors, lock) -> None:
    while time.monotonic() < deadline:
        for name, action in session.actions():
            if time.monotonic() >= deadline:
                return
            start = time.perf_counter()
            try:
                action()
            except Exception as error:  # noqa: BLE001 - every failure is counted and shown
                with lock:
                    errors.append(f"{name}: {type(error).__name__}: {error}")
            with lock:
                latencies[name].append(time.perf_counter() - start)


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
    parser.add_argument("--matcher", default="sift")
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
        database = folder / "gt.sqlite"
        sessions = [Session(url, i, pairs, database, args.matcher) for i in range(args.sessions)]
        for _, action in sessions[0].actions():  # warm-up: models loaded, caches filled
            action()
        sampler.mark("after warm-up")
        latencies, errors, lock = defaultdict(list), [], threading.Lock()
        begin = time.monotonic()
        deadline = begin + args.seconds
        threads = [
            threading.Thread(target=drive, args=(s, deadline, latencies, errors, lock))
            for s in sessions
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        end = time.monotonic()
        sampler.mark("end")
        for session in sessions:
            session.client.close()
        time.sleep(RELEASE_WAIT_S)
        sampler.mark("after sessions closed")
        sampler.stop()
        problems = stop_server(server, folder / "tmp")

    report(args, latencies, errors, sampler, begin, end)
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


def report(args, latencies, errors, sampler, begin, end) -> None:
    total = sum(len(v) for v in latencies.values())
    print(
        f"{args.sessions} sessions for {end - begin:.0f} s, matcher {args.matcher}, "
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
    peak = sampler.peak()
    rows = [*sampler.marks.items()][:2] + [("peak", peak)] + [*sampler.marks.items()][2:]
    print("server " + ", ".join(f"{n}: {r / 1024**2:.0f} MiB / {f} fds" for n, (r, f) in rows))


if __name__ == "__main__":
    sys.exit(main())
