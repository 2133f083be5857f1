"""Where a tuning study lives: optuna storages that many independent workers can open at once.

Three kinds, by what ``--storage`` names:

- a journal file (``study.log``, ``study.journal`` or ``journal:PATH``): optuna's append-only
  JournalStorage, made for many processes on one machine or on a shared file system (NFS);
  opening it is always safe.
- SQLite (``sqlite:///study.db``): one machine. optuna creates the schema of a new database
  without any lock, so workers that open a new file together collide ("table studies already
  exists", "UNIQUE constraint failed: alembic_version"); here the schema is created under an
  exclusive lock on ``study.db.lock`` beside the database.
- PostgreSQL (``postgresql://user:pw@host/db``): many machines. The schema of a new database
  is created under an advisory lock held by the server itself, since workers on other
  machines share no file. Other RDB URLs are opened as optuna opens them.
"""

from __future__ import annotations

import contextlib
import importlib.util
import re
from collections.abc import Iterator
from pathlib import Path

__all__ = ["JOURNAL_SUFFIXES", "describe", "journal_path", "open_storage"]

JOURNAL_SUFFIXES = (".log", ".journal")
_LOCK_KEY = 0x6573656B66  # "esekf": one advisory-lock key for every esekf worker


def journal_path(storage: str) -> str | None:
    """The journal file ``storage`` names, or None when it names something else."""
    if storage.startswith("journal:"):
        rest = storage[len("journal:") :]
        return rest[2:] if rest.startswith("//") else rest
    if "://" not in storage and Path(storage).suffix in JOURNAL_SUFFIXES:
        return storage
    return None


def describe(storage: str) -> str:
    """``storage`` as it may be printed: as the user wrote it, less an RDB URL's password."""
    if journal_path(storage) is not None:
        return storage
    return re.sub(r"^([\w+.-]+://[^:/@?]*):[^@/]*@", r"\1:***@", storage)


def open_storage(storage: str | None):
    """An optuna storage for ``storage`` (None: in memory, for this process only).

    Raises ValueError with a one-line reason when it cannot be opened.
    """
    if storage is None:
        return None
    path = journal_path(storage)
    if path is not None:
        return _journal(storage, path)
    if "://" not in storage:
        raise ValueError(
            f"--storage {storage}: expected a journal file (study.log), sqlite:///study.db "
            "or an RDB URL such as postgresql://user:pw@host/db"
        )
    return _rdb(storage)


def _journal(storage: str, path: str):
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if not path:
        raise ValueError(f"--storage {storage}: no file name after journal:")
    p = Path(path)
    if not p.parent.is_dir():
        raise ValueError(f"--storage {storage}: folder {p.parent} does not exist")
    if p.is_dir():
        raise ValueError(f"--storage {storage}: {p} is a folder, not a journal file")
    try:
        return JournalStorage(JournalFileBackend(str(p)))
    except OSError as e:
        raise ValueError(f"--storage {storage}: {e.strerror or e}") from None


def _rdb(storage: str):
    import sqlalchemy
    from optuna.storages import RDBStorage

    shown = describe(storage)
    try:
        url = sqlalchemy.engine.make_url(storage)
        url.get_dialect()
    except sqlalchemy.exc.NoSuchModuleError:
        raise ValueError(f"--storage {shown}: unknown kind of database {url.drivername!r}") from None
    except (sqlalchemy.exc.ArgumentError, ValueError):  # ValueError: a port that is not a number
        raise ValueError(
            f"--storage {shown}: not a database URL (kind://user:pw@host:port/database)"
        ) from None
    backend = url.get_backend_name()
    if url.drivername == "postgresql":
        # SQLAlchemy's default driver changed (psycopg2 up to 2.0, psycopg 3 from 2.1): take
        # whichever is installed, so that a plain postgresql:// URL works with either.
        for driver in ("psycopg", "psycopg2"):
            if importlib.util.find_spec(driver) is not None:
                storage = url.set(drivername=f"postgresql+{driver}").render_as_string(hide_password=False)
                url = sqlalchemy.engine.make_url(storage)
                break
    engine_kwargs: dict = {}
    if backend == "sqlite":
        # Workers wait for each other's writes instead of failing with "database is locked".
        engine_kwargs = {"connect_args": {"timeout": 60}}
    try:
        with _schema_lock(url, shown):
            return RDBStorage(storage, engine_kwargs=engine_kwargs)
    except ImportError:
        raise ValueError(
            f"--storage {shown}: the Python driver for {backend} is not installed"
            + (" (pip install esekf[postgres])" if backend == "postgresql" else "")
        ) from None
    except sqlalchemy.exc.SQLAlchemyError as e:
        first = str(getattr(e, "orig", None) or e).strip().splitlines()
        raise ValueError(
            f"--storage {shown}: cannot open: {first[0] if first else type(e).__name__}"
        ) from None


@contextlib.contextmanager
def _schema_lock(url, shown: str) -> Iterator[None]:
    """Held while optuna creates (or checks) the schema, by every worker of every machine."""
    backend = url.get_backend_name()
    if backend == "sqlite":
        db = url.database
        if not db or db == ":memory:":
            yield  # private to this process: nobody to race with
            return
        parent = Path(db).parent
        if not parent.is_dir():
            raise ValueError(f"--storage {shown}: folder {parent} does not exist")
        with _file_lock(Path(db + ".lock")):
            yield
        return
    if backend == "postgresql":
        import sqlalchemy

        engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
        try:
            with engine.connect() as conn:
                # session-level: held until this connection closes, whatever happens inside
                conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": _LOCK_KEY})
                yield
        finally:
            engine.dispose()
        return
    yield  # other databases: optuna's own creation (rarely shared by simultaneous workers)


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created if need be), waiting for other processes."""
    try:
        import fcntl
    except ImportError:  # Windows: no flock; fall back to optuna's unguarded creation
        yield
        return
    with open(path, "a") as f:
        # blocks until the holder is done; the kernel releases it if the holder dies
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
