"""The durable transition log ``S_t = (E_t, a_t, r_t, E_{t+1})``, kept apart from the bank.

SQLite in WAL mode. Each episode is committed in one transaction together with its summary
row, so a crash mid-episode leaves no trace of that episode (it is rolled back, never
half-read), and resuming a run first deletes the episodes after its last checkpoint, so
nothing is ever duplicated.

Tables::

    meta(key, value)                         format and version
    episodes(episode, ..., summary columns)  one row per finished episode
    transitions(episode, step, n_events, events, context, action_x/y/z, reward, outcome)
    final_events(episode, n_events, events, context)   the list after the last step
    episode_extras(episode, data)            optional per-episode counters as JSON (refinement
                                             levers); covered by the episode's hash

``events`` is float32 ``[n,13]`` bytes, ``context`` float32 ``[ego velocity, goal delta]``. The
view ``transition_tuples`` pairs every transition with its successor list ``E_{t+1}``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from era.errors import DataFormatError
from era.world.events import EVENT_DIM, Observation

FORMAT, VERSION = "era-transition-log", 2  # 2: every episode row carries the hash of its content

EPISODE_COLUMNS = (
    ("episode", "INTEGER PRIMARY KEY"), ("seed", "INTEGER"), ("profile", "TEXT"), ("difficulty", "REAL"),
    ("steps", "INTEGER"), ("reached", "INTEGER"), ("engaged_steps", "INTEGER"), ("success_rate", "REAL"),
    ("collision_rate", "REAL"), ("warning_rate", "REAL"), ("r_phys", "REAL"), ("j_perf", "REAL"),
    ("bank_size", "INTEGER"), ("appended", "INTEGER"), ("merged", "INTEGER"), ("replaced", "INTEGER"),
    ("downweighted", "INTEGER"), ("mean_reliability", "REAL"), ("psi_max_singular_value", "REAL"),
    ("wall_s", "REAL"), ("content_sha256", "TEXT"),
)
#: The summary columns an episode's hash covers (all but the hash itself).
_HASHED = tuple(c for c, _ in EPISODE_COLUMNS if c != "content_sha256")


def _plain(v: Any) -> Any:
    """A value as SQLite gives it back (numpy scalars and bools as plain numbers)."""
    if isinstance(v, np.generic):
        v = v.item()
    return int(v) if isinstance(v, bool) else v


def _episode_digest(rows: list[tuple], final: tuple, summary: list[Any], extras: str | None = None) -> str:
    """SHA-256 over an episode's transition rows, final list, summary and extras (if any), as stored."""
    h = hashlib.sha256()
    for row in rows:
        h.update(repr(tuple(row)).encode())
    h.update(repr(tuple(final)).encode())
    h.update(repr(tuple(summary)).encode())
    if extras is not None:  # episodes without extras hash as before
        h.update(extras.encode())
    return h.hexdigest()


_EXTRAS = "CREATE TABLE IF NOT EXISTS episode_extras(episode INTEGER PRIMARY KEY, data TEXT NOT NULL)"
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS episodes({", ".join(f"{n} {t}" for n, t in EPISODE_COLUMNS)});
CREATE TABLE IF NOT EXISTS transitions(
    episode INTEGER NOT NULL, step INTEGER NOT NULL, n_events INTEGER NOT NULL, events BLOB NOT NULL,
    context BLOB NOT NULL, action_x REAL, action_y REAL, action_z REAL, reward REAL, outcome INTEGER,
    PRIMARY KEY(episode, step));
CREATE TABLE IF NOT EXISTS final_events(
    episode INTEGER PRIMARY KEY, n_events INTEGER NOT NULL, events BLOB NOT NULL, context BLOB NOT NULL);
{_EXTRAS};
CREATE VIEW IF NOT EXISTS transition_tuples AS
    SELECT t.episode, t.step, t.n_events, t.events, t.context, t.action_x, t.action_y, t.action_z, t.reward,
           t.outcome, COALESCE(n.n_events, f.n_events) AS next_n_events, COALESCE(n.events, f.events) AS next_events,
           COALESCE(n.context, f.context) AS next_context
    FROM transitions t
    LEFT JOIN transitions n ON n.episode = t.episode AND n.step = t.step + 1
    LEFT JOIN final_events f ON f.episode = t.episode AND n.step IS NULL;
"""


def _pack(obs: Observation) -> tuple[int, bytes, bytes]:
    ev = obs.events[0][obs.mask[0]].astype(np.float32)
    ctx = np.concatenate([obs.ego_velocity[0], obs.goal_delta[0]]).astype(np.float32)
    return len(ev), ev.tobytes(), ctx.tobytes()


def unpack_events(n: int, blob: bytes) -> np.ndarray:
    """The [n,13] float32 event list stored in a blob."""
    return np.frombuffer(blob, dtype=np.float32).reshape(n, EVENT_DIM)


class TransitionLog:
    """Open (or create) a log; refuses files of another format or version."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists()
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            if fresh:
                self.db.executescript(_SCHEMA)
                self.db.executemany("INSERT INTO meta VALUES (?, ?)", [("format", FORMAT), ("version", str(VERSION))])
            meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
            if meta.get("format") == FORMAT:
                self.db.execute(_EXTRAS)  # logs written before the extras table get an empty one
        except sqlite3.DatabaseError as exc:
            raise DataFormatError(f"{self.path}: not an ERA transition log ({exc})") from None
        if meta.get("format") != FORMAT:
            raise DataFormatError(f"{self.path}: not an ERA transition log (format {meta.get('format')!r})")
        if meta.get("version") != str(VERSION):
            raise DataFormatError(f"{self.path}: transition log version {meta.get('version')!r}, this ERA reads {VERSION}")

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "TransitionLog":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def write_episode(self, summary: dict[str, Any], observations: list[Observation], final: Observation,
                      actions: np.ndarray, rewards: np.ndarray, outcomes: np.ndarray,
                      extras: dict[str, Any] | None = None) -> None:
        """Commit one finished episode (its transitions, final list, summary and optional ``extras``,
        plain JSON values that :meth:`episodes` merges into the summary) atomically."""
        ep = int(summary["episode"])
        rows = []
        for t, obs in enumerate(observations):
            n, ev, ctx = _pack(obs)
            a = actions[t]
            rows.append((ep, t, n, ev, ctx, float(a[0]), float(a[1]), float(a[2]), float(rewards[t]), int(outcomes[t])))
        fn, fev, fctx = _pack(final)
        values = [_plain(summary.get(c)) for c in _HASHED]
        data = None if extras is None else json.dumps(extras, sort_keys=True)
        digest = _episode_digest(rows, (ep, fn, fev, fctx), values, data)
        cols = [*_HASHED, "content_sha256"]
        cur = self.db.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            cur.executemany("INSERT INTO transitions VALUES (?,?,?,?,?,?,?,?,?,?)", rows)
            cur.execute("INSERT INTO final_events VALUES (?,?,?,?)", (ep, fn, fev, fctx))
            cur.execute(f"INSERT INTO episodes({','.join(cols)}) VALUES ({','.join('?' * len(cols))})",
                        [*values, digest])
            if data is not None:
                cur.execute("INSERT INTO episode_extras VALUES (?, ?)", (ep, data))
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise

    def verify(self, episodes: list[int] | None = None) -> int:
        """Recompute the hash of every (or the given) episode; a mismatch raises DataFormatError
        naming the episode. Returns how many episodes were checked."""
        cols = ",".join([*_HASHED, "content_sha256"])
        where = "" if episodes is None else f" WHERE episode IN ({','.join(str(int(e)) for e in episodes)})"
        summaries = self.db.execute(f"SELECT {cols} FROM episodes{where} ORDER BY episode").fetchall()
        for row in summaries:
            ep = row[0]
            rows = self.db.execute("SELECT * FROM transitions WHERE episode = ? ORDER BY step", (ep,)).fetchall()
            final = self.db.execute("SELECT * FROM final_events WHERE episode = ?", (ep,)).fetchone()
            extras = self.db.execute("SELECT data FROM episode_extras WHERE episode = ?", (ep,)).fetchone()
            if final is None or _episode_digest(rows, final, list(row[:-1]), extras and extras[0]) != row[-1]:
                raise DataFormatError(f"{self.path}: episode {ep} does not match its content hash (corrupted log)")
        return len(summaries)

    def truncate(self, first_episode: int) -> int:
        """Delete every episode ``>= first_episode`` (resume from a checkpoint); returns how many."""
        cur = self.db.cursor()
        cur.execute("BEGIN IMMEDIATE")
        n = cur.execute("SELECT COUNT(*) FROM episodes WHERE episode >= ?", (first_episode,)).fetchone()[0]
        for table in ("transitions", "final_events", "episode_extras", "episodes"):
            cur.execute(f"DELETE FROM {table} WHERE episode >= ?", (first_episode,))
        cur.execute("COMMIT")
        return int(n)

    def episodes(self) -> list[dict[str, Any]]:
        """Every finished episode's summary, in order (its extras merged in)."""
        cur = self.db.execute(f"SELECT {','.join(_HASHED)} FROM episodes ORDER BY episode")
        names = [d[0] for d in cur.description]
        summaries = [dict(zip(names, row)) for row in cur.fetchall()]
        extras = dict(self.db.execute("SELECT episode, data FROM episode_extras").fetchall())
        return [{**s, **json.loads(extras[s["episode"]])} if s["episode"] in extras else s for s in summaries]

    def transitions(self, episode: int) -> dict[str, Any]:
        """One episode's tuples: ``events`` / ``next_events`` lists of [n,13] arrays, actions, rewards, outcomes
        (verified against the episode's hash first)."""
        self.verify([episode])
        rows = self.db.execute(
            "SELECT n_events, events, action_x, action_y, action_z, reward, outcome, next_n_events, next_events "
            "FROM transition_tuples WHERE episode = ? ORDER BY step", (episode,)).fetchall()
        return {
            "events": [unpack_events(r[0], r[1]) for r in rows],
            "actions": np.array([r[2:5] for r in rows], dtype=np.float64).reshape(-1, 3),
            "rewards": np.array([r[5] for r in rows]), "outcomes": np.array([r[6] for r in rows], dtype=np.int8),
            "next_events": [unpack_events(r[7], r[8]) for r in rows],
        }
