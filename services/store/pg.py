"""A throwaway PostgreSQL server on loopback, for tests and trials of ``store.database``.

``initdb`` refuses to run as root, so under root the server runs as ``nobody`` (the folder is
handed to it). Nothing listens beyond 127.0.0.1; the Unix socket lives in the folder too.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

_SEARCH = ("/usr/lib/postgresql/17/bin", "/usr/lib/postgresql/16/bin", "/usr/lib/postgresql/15/bin")


def _tool(name: str) -> str:
    found = shutil.which(name)
    if found:
        return found
    for folder in _SEARCH:
        if (Path(folder) / name).exists():
            return str(Path(folder) / name)
    raise FileNotFoundError(
        f"{name} not found: install PostgreSQL (Debian: apt-get install -y postgresql)")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class TempPostgres:
    """A PostgreSQL server in a temporary folder; use as a context manager.

    Parameters
    ----------
    start_timeout_s : float
        How long ``pg_ctl start`` may take, seconds.

    Attributes
    ----------
    url : str
        ``postgresql://`` URL of the ``postgres`` database (user ``walkweigh``, trust auth).
    """

    def __init__(self, start_timeout_s: float = 60.0) -> None:
        if start_timeout_s <= 0:
            raise ValueError(f"start_timeout_s must be > 0, got {start_timeout_s!r}")
        self.start_timeout_s = start_timeout_s
        self.folder = Path(tempfile.mkdtemp(prefix="walkweigh-pg-"))
        self.port = _free_port()
        self.url = f"postgresql://walkweigh@127.0.0.1:{self.port}/postgres"
        self._user = "nobody" if os.geteuid() == 0 else None
        self._started = False

    def _run(self, *argv: str) -> None:
        cp = subprocess.run(argv, user=self._user, capture_output=True, text=True,
                            timeout=self.start_timeout_s, cwd=self.folder, check=False)
        if cp.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} failed ({cp.returncode}): {cp.stderr.strip()}")

    def start(self) -> TempPostgres:
        """Create the cluster and start the server; return self."""
        if self._user is not None:
            import pwd

            pw = pwd.getpwnam(self._user)
            os.chown(self.folder, pw.pw_uid, pw.pw_gid)
        data = self.folder / "data"
        self._run(_tool("initdb"), "-D", str(data), "-U", "walkweigh", "--auth=trust",
                  "--encoding=UTF8", "--no-sync")
        opts = (f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.folder} "
                "-c fsync=off -c max_connections=20")
        self._run(_tool("pg_ctl"), "-D", str(data), "-o", opts, "-l", str(self.folder / "log"),
                  "-w", "-t", str(int(self.start_timeout_s)), "start")
        self._started = True
        return self

    def fresh_database(self, name: str) -> str:
        """Create an empty database and return its URL."""
        import psycopg

        with psycopg.connect(self.url, autocommit=True) as con:
            con.execute(f'DROP DATABASE IF EXISTS "{name}"')
            con.execute(f'CREATE DATABASE "{name}"')
        return self.url.rsplit("/", 1)[0] + f"/{name}"

    def stop(self) -> None:
        """Stop the server and delete its folder."""
        if self._started:
            self._run(_tool("pg_ctl"), "-D", str(self.folder / "data"), "-m", "fast", "-w", "stop")
            self._started = False
        for _ in range(20):
            try:
                shutil.rmtree(self.folder)
                return
            except OSError:
                time.sleep(0.1)

    def __enter__(self) -> TempPostgres:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
