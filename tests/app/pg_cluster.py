"""A throw-away PostgreSQL cluster for tests: initdb + pg_ctl as an unprivileged user on a free loopback port."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path


def find_pg_bin(name: str) -> str | None:
    """On PATH (this image: /usr/local/bin), else Debian's /usr/lib/postgresql/<major>/bin (newest first)."""
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"),
                        key=lambda p: int(Path(p).parts[-3]) if Path(p).parts[-3].isdigit() else 0, reverse=True)
    return candidates[0] if candidates else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pg_user() -> str | None:
    """The user to run the server as: ourselves if unprivileged; as root, 'postgres' (created if missing)."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "doorkit-pg"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            continue
    subprocess.run(["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "doorkit-pg"],
                   check=True, capture_output=True)
    return "doorkit-pg"


class PgCluster:
    def __init__(self):
        self.initdb, self.pg_ctl = find_pg_bin("initdb"), find_pg_bin("pg_ctl")
        if not self.initdb or not self.pg_ctl:
            raise RuntimeError("PostgreSQL binaries (initdb, pg_ctl) not found on PATH or in /usr/lib/postgresql/*/bin; "
                               "`make test` installs Debian's postgresql")
        self.user = _pg_user()
        self.root = Path(tempfile.mkdtemp(prefix="doorkit-pg-"))
        self.data = self.root / "data"
        self.port = free_port()
        if self.user:
            info = pwd.getpwnam(self.user)
            os.chown(self.root, info.pw_uid, info.pw_gid)
        os.chmod(self.root, 0o755)

    def _run(self, *cmd: str, check: bool = True) -> subprocess.CompletedProcess:
        argv = list(cmd)
        if self.user:
            argv = ["runuser", "-u", self.user, "--", *argv]
        return subprocess.run(argv, check=check, capture_output=True, text=True, cwd=self.root, timeout=120)

    def start(self) -> "PgCluster":
        self._run(self.initdb, "-D", str(self.data), "-U", "doorkit", "--auth=trust", "-E", "UTF8", "--no-sync",
                  "--locale=C")
        options = (f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 -c fsync=off "
                   "-c synchronous_commit=off -c full_page_writes=off -c max_connections=200")
        result = self._run(self.pg_ctl, "-D", str(self.data), "-l", str(self.root / "server.log"), "-o", options,
                           "-w", "-t", "60", "start", check=False)
        if result.returncode != 0:
            log = (self.root / "server.log").read_text() if (self.root / "server.log").exists() else ""
            raise RuntimeError(f"pg_ctl start failed: {result.stderr}\n{log}")
        return self

    @property
    def admin_url(self) -> str:
        return f"postgresql+psycopg://doorkit@127.0.0.1:{self.port}/postgres"

    def create_database(self, name: str, template: str | None = None) -> str:
        """A new database (a file copy of ``template`` when given: much faster than migrating again)."""
        import psycopg

        with psycopg.connect(f"host=127.0.0.1 port={self.port} user=doorkit dbname=postgres", autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else ""))
        return f"postgresql+psycopg://doorkit@127.0.0.1:{self.port}/{name}"

    def stop(self) -> None:
        if self.data.exists():
            self._run(self.pg_ctl, "-D", str(self.data), "-m", "immediate", "-w", "-t", "15", "stop", check=False)
        shutil.rmtree(self.root, ignore_errors=True)
