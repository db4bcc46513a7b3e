"""The landmark ground-truth store: SQLite (WAL), one transaction per edit.

Projects hold image pairs; images are identified by the SHA-256 of their file, with
their original size and a file reference; landmark pairs carry the annotator and
timestamps. Every add, move and delete is appended to the edit history, so undo and
redo replay it and nothing is ever silently overwritten. Several processes may edit
at once: each edit is one ``BEGIN IMMEDIATE`` transaction, so a crash loses at most
the edit in flight.

Coordinates: pixels of the original images, (x, y), (0, 0) = centre of the top-left
pixel; point 0 is in image 0 (moving), point 1 in image 1 (fixed).
"""

from __future__ import annotations

import json
import math
import sqlite3
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

SCHEMA_VERSION = 3
DEFAULT_DATABASE = Path("annotations.sqlite")  # in the working folder; every entry point takes --db
# Migration k brings a database from version k - 1 to k; run in order, each in a transaction.
MIGRATIONS = {
    1: """
        CREATE TABLE projects (id INTEGER PRIMARY KEY, name TEXT UNIQUE NOT NULL,
                               created_at TEXT NOT NULL);
        CREATE TABLE images (id INTEGER PRIMARY KEY, sha256 TEXT UNIQUE NOT NULL,
                             width INTEGER NOT NULL, height INTEGER NOT NULL, path TEXT);
        CREATE TABLE pairs (id INTEGER PRIMARY KEY,
                            project_id INTEGER NOT NULL REFERENCES projects(id),
                            image0_id INTEGER NOT NULL REFERENCES images(id),
                            image1_id INTEGER NOT NULL REFERENCES images(id),
                            name TEXT NOT NULL, UNIQUE (project_id, name));
        CREATE TABLE landmarks (id INTEGER PRIMARY KEY,
                                pair_id INTEGER NOT NULL REFERENCES pairs(id),
                                x0 REAL NOT NULL, y0 REAL NOT NULL, x1 REAL NOT NULL,
                                y1 REAL NOT NULL, annotator TEXT NOT NULL,
                                created_at TEXT NOT NULL, updated_at TEXT NOT NULL,
                                deleted INTEGER NOT NULL DEFAULT 0);
        CREATE TABLE edits (id INTEGER PRIMARY KEY,
                            pair_id INTEGER NOT NULL REFERENCES pairs(id),
                            landmark_id INTEGER NOT NULL REFERENCES landmarks(id),
                            kind TEXT NOT NULL CHECK (kind IN ('add', 'move', 'delete')),
                            before TEXT, after TEXT, annotator TEXT NOT NULL, at TEXT NOT NULL,
                            undone INTEGER NOT NULL DEFAULT 0,
                            discarded INTEGER NOT NULL DEFAULT 0);
        CREATE INDEX landmarks_by_pair ON landmarks (pair_id);
        CREATE INDEX edits_by_pair ON edits (pair_id, id);
    """,
    # The diagonal an imported pair table gives for rTRE (ANHIR rounds it); NULL = computed
    # from the target image's size.
    2: "ALTER TABLE pairs ADD COLUMN diagonal1 REAL",
    # The geometric model a project is scored with (an imported data set's); NULL = unset.
    3: "ALTER TABLE projects ADD COLUMN model TEXT",
}
NAME_RULE = "1-120 characters, no '/', '\\', control characters or leading '.'"


class StoreError(ValueError):
    """A request the store cannot honour; the message says why."""


def checked_name(kind: str, name: str) -> str:
    """``name`` when it is safe as a project or pair name (it also names exported files)."""
    text = str(name).strip()
    if (
        not 1 <= len(text) <= 120
        or text.startswith(".")
        or any(c in "/\\" or ord(c) < 32 for c in text)
    ):
        raise StoreError(f"{kind} name {name!r} is not allowed: {NAME_RULE}")
    return text


@dataclass(frozen=True)
class Pair:
    id: int
    name: str
    image0: int
    image1: int
    diagonal1: float | None  # from an imported pair table; None = from the target's size


@dataclass(frozen=True)
class Landmark:
    id: int
    x0: float
    y0: float
    x1: float
    y1: float
    annotator: str
    created_at: str
    updated_at: str


@dataclass(frozen=True)
class ImageRecord:
    id: int
    sha256: str
    width: int
    height: int
    path: str | None


def _annotator(name: str) -> str:
    if not str(name).strip():
        raise StoreError("an edit needs an annotator name")
    return str(name).strip()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


class LandmarkStore:
    """One database file; safe to open from several processes at once."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")  # a committed edit survives power loss
        self.db.execute("PRAGMA foreign_keys=ON")
        self._migrate()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> LandmarkStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # Schema -----------------------------------------------------------------

    def schema_version(self) -> int:
        return int(self.db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        current = self.schema_version()
        if current > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} has schema version {current}; this program knows "
                f"up to {SCHEMA_VERSION}. Upgrade MatchAnything Studio."
            )
        for version in range(current + 1, SCHEMA_VERSION + 1):
            with self._transaction() as db:
                if int(db.execute("PRAGMA user_version").fetchone()[0]) >= version:
                    continue  # another process migrated meanwhile
                for statement in MIGRATIONS[version].split(";"):
                    if statement.strip():
                        db.execute(statement)
                db.execute(f"PRAGMA user_version = {version}")

    def _transaction(self):
        store = self

        class Transaction:
            def __enter__(self):
                store.db.execute("BEGIN IMMEDIATE")
                return store.db

            def __exit__(self, kind, value, traceback):
                store.db.execute("COMMIT" if kind is None else "ROLLBACK")

        return Transaction()

    # Projects, images, pairs ------------------------------------------------

    def project(self, name: str) -> int:
        """The id of the project ``name``, created when new."""
        name = checked_name("project", name)
        with self._transaction() as db:
            db.execute(
                "INSERT OR IGNORE INTO projects (name, created_at) VALUES (?, ?)", (name, _now())
            )
            return db.execute("SELECT id FROM projects WHERE name = ?", (name,)).fetchone()[0]

    def set_project_model(self, name: str, model: str) -> None:
        """Record the geometric model project ``name`` is scored with (created when new)."""
        project_id = self.project(name)
        with self._transaction() as db:
            db.execute("UPDATE projects SET model = ? WHERE id = ?", (model, project_id))

    def project_model(self, name: str) -> str | None:
        """The model recorded for project ``name``, None when unset or no such project."""
        row = self.db.execute("SELECT model FROM projects WHERE name = ?", (name,)).fetchone()
        return row[0] if row else None

    def projects(self) -> list[str]:
        return [row[0] for row in self.db.execute("SELECT name FROM projects ORDER BY name")]

    def image(self, sha256: str, width: int, height: int, path: str | None = None) -> int:
        """The id of an image by content hash; its size must agree with what is stored."""
        with self._transaction() as db:
            row = db.execute(
                "SELECT id, width, height FROM images WHERE sha256 = ?", (sha256,)
            ).fetchone()
            if row:
                if (row[1], row[2]) != (width, height):
                    raise StoreError(
                        f"image {sha256[:12]} is stored as {row[1]}x{row[2]}, not {width}x{height}"
                    )
                return row[0]
            return db.execute(
                "INSERT INTO images (sha256, width, height, path) VALUES (?, ?, ?, ?)",
                (sha256, width, height, path),
            ).lastrowid

    def image_record(self, image_id: int) -> ImageRecord:
        row = self.db.execute(
            "SELECT id, sha256, width, height, path FROM images WHERE id = ?", (image_id,)
        ).fetchone()
        if row is None:
            raise StoreError(f"no image with id {image_id}")
        return ImageRecord(*row)

    def add_pair(
        self, project: str, name: str, image0: int, image1: int, diagonal1: float | None = None
    ) -> int:
        name = checked_name("pair", name)
        project_id = self.project(project)
        for image in (image0, image1):
            self.image_record(image)
        with self._transaction() as db:
            existing = db.execute(
                "SELECT id, image0_id, image1_id FROM pairs WHERE project_id = ? AND name = ?",
                (project_id, name),
            ).fetchone()
            if existing:
                if existing[1:] != (image0, image1):
                    raise StoreError(f"pair {name!r} of {project!r} holds other images")
                return existing[0]
            return db.execute(
                "INSERT INTO pairs (project_id, image0_id, image1_id, name, diagonal1) "
                "VALUES (?, ?, ?, ?, ?)",
                (project_id, image0, image1, name, diagonal1),
            ).lastrowid

    def pairs(self, project: str) -> list[Pair]:
        """The pairs of a project, oldest first."""
        return [
            Pair(*row)
            for row in self.db.execute(
                "SELECT pairs.id, pairs.name, image0_id, image1_id, diagonal1 FROM pairs JOIN "
                "projects ON projects.id = project_id WHERE projects.name = ? ORDER BY pairs.id",
                (project,),
            )
        ]

    def pair(self, pair_id: int) -> Pair:
        row = self.db.execute(
            "SELECT id, name, image0_id, image1_id, diagonal1 FROM pairs WHERE id = ?", (pair_id,)
        ).fetchone()
        if row is None:
            raise StoreError(f"no image pair with id {pair_id}")
        return Pair(*row)

    def check_points(self, pair_id: int, x0: float, y0: float, x1: float, y1: float) -> None:
        """Refuse a landmark outside its images (pixel centres run from 0 to size - 1;
        a point may sit anywhere on the border pixels, i.e. within half a pixel)."""
        pair = self.pair(pair_id)
        for index, image, x, y in ((0, pair.image0, x0, y0), (1, pair.image1, x1, y1)):
            record = self.image_record(image)
            inside = -0.5 <= x <= record.width - 0.5 and -0.5 <= y <= record.height - 0.5
            if not (inside and math.isfinite(x) and math.isfinite(y)):
                raise StoreError(
                    f"point ({x:g}, {y:g}) is outside image {index} "
                    f"({record.width}x{record.height} pixels)"
                )

    # Landmarks and their history ---------------------------------------------

    def landmarks(self, pair_id: int) -> list[Landmark]:
        """The live landmark pairs of a pair, in creation order."""
        return [
            Landmark(*row)
            for row in self.db.execute(
                "SELECT id, x0, y0, x1, y1, annotator, created_at, updated_at FROM landmarks "
                "WHERE pair_id = ? AND deleted = 0 ORDER BY id",
                (pair_id,),
            )
        ]

    def add(self, pair_id: int, x0: float, y0: float, x1: float, y1: float, annotator: str) -> int:
        self.check_points(pair_id, x0, y0, x1, y1)
        annotator = _annotator(annotator)
        with self._transaction() as db:
            now = _now()
            landmark = db.execute(
                "INSERT INTO landmarks (pair_id, x0, y0, x1, y1, annotator, created_at, "
                "updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (pair_id, x0, y0, x1, y1, annotator, now, now),
            ).lastrowid
            self._record(db, pair_id, landmark, "add", None, [x0, y0, x1, y1], annotator, now)
            return landmark

    def move(
        self, landmark_id: int, x0: float, y0: float, x1: float, y1: float, annotator: str
    ) -> None:
        annotator = _annotator(annotator)
        with self._transaction() as db:
            pair_id, before = self._live(db, landmark_id)
            self.check_points(pair_id, x0, y0, x1, y1)
            now = _now()
            db.execute(
                "UPDATE landmarks SET x0 = ?, y0 = ?, x1 = ?, y1 = ?, updated_at = ? WHERE id = ?",
                (x0, y0, x1, y1, now, landmark_id),
            )
            self._record(db, pair_id, landmark_id, "move", before, [x0, y0, x1, y1], annotator, now)

    def delete(self, landmark_id: int, annotator: str) -> None:
        annotator = _annotator(annotator)
        with self._transaction() as db:
            pair_id, before = self._live(db, landmark_id)
            now = _now()
            db.execute(
                "UPDATE landmarks SET deleted = 1, updated_at = ? WHERE id = ?", (now, landmark_id)
            )
            self._record(db, pair_id, landmark_id, "delete", before, None, annotator, now)

    def undo(self, pair_id: int) -> bool:
        """Revert the pair's latest edit that is not undone; False when there is none."""
        with self._transaction() as db:
            row = db.execute(
                "SELECT id, landmark_id, before FROM edits WHERE pair_id = ? AND "
                "undone = 0 ORDER BY id DESC LIMIT 1",
                (pair_id,),
            ).fetchone()
            if row is None:
                return False
            self._apply(db, row[1], json.loads(row[2]) if row[2] else None)
            db.execute("UPDATE edits SET undone = 1 WHERE id = ?", (row[0],))
            return True

    def redo(self, pair_id: int) -> bool:
        """Re-apply the oldest undone edit after the last live one; False when none."""
        with self._transaction() as db:
            last_live = db.execute(
                "SELECT COALESCE(MAX(id), 0) FROM edits WHERE pair_id = ? AND undone = 0",
                (pair_id,),
            ).fetchone()[0]
            row = db.execute(
                "SELECT id, landmark_id, after FROM edits WHERE pair_id = ? AND "
                "undone = 1 AND discarded = 0 AND id > ? ORDER BY id LIMIT 1",
                (pair_id, last_live),
            ).fetchone()
            if row is None:
                return False
            self._apply(db, row[1], json.loads(row[2]) if row[2] else None)
            db.execute("UPDATE edits SET undone = 0 WHERE id = ?", (row[0],))
            return True

    def history(self, pair_id: int) -> list[tuple[str, int, bool]]:
        """(kind, landmark id, undone) of every edit of a pair, oldest first."""
        return [
            (kind, landmark, bool(undone))
            for kind, landmark, undone in self.db.execute(
                "SELECT kind, landmark_id, undone FROM edits WHERE pair_id = ? ORDER BY id",
                (pair_id,),
            )
        ]

    def _live(self, db, landmark_id: int):
        row = db.execute(
            "SELECT pair_id, x0, y0, x1, y1 FROM landmarks WHERE id = ? AND deleted = 0",
            (landmark_id,),
        ).fetchone()
        if row is None:
            raise StoreError(f"no landmark {landmark_id} (deleted, or never existed)")
        return row[0], list(row[1:])

    def _apply(self, db, landmark_id: int, state: list[float] | None) -> None:
        """Set a landmark to a recorded state (None = deleted)."""
        if state is None:
            db.execute(
                "UPDATE landmarks SET deleted = 1, updated_at = ? WHERE id = ?",
                (_now(), landmark_id),
            )
        else:
            db.execute(
                "UPDATE landmarks SET x0 = ?, y0 = ?, x1 = ?, y1 = ?, deleted = 0, updated_at = ? "
                "WHERE id = ?",
                (*state, _now(), landmark_id),
            )

    @staticmethod
    def _record(db, pair_id, landmark_id, kind, before, after, annotator, at) -> None:
        # A new edit ends the redo chain: undone edits stay in the history, no longer redoable.
        db.execute("UPDATE edits SET discarded = 1 WHERE pair_id = ? AND undone = 1", (pair_id,))
        db.execute(
            "INSERT INTO edits (pair_id, landmark_id, kind, before, after, annotator, at) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            (
                pair_id,
                landmark_id,
                kind,
                json.dumps(before) if before else None,
                json.dumps(after) if after else None,
                annotator,
                at,
            ),
        )
