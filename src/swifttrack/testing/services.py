"""Real services for the cluster tests and the fault soak: PostgreSQL databases, an MLflow server.

PostgreSQL comes from the environment variable :data:`PG_ENV` (an admin DSN such as
``postgresql+psycopg://user:pw@127.0.0.1:PORT/db`` of a role with CREATEDB;
``scripts/pg_local.sh`` starts one). :func:`fresh_db` makes an empty database per use;
:class:`MlflowServer` runs ``mlflow server`` on it on a free loopback port, the password
handed over in ``PGPASSWORD`` only (never on a command line). Used by ``tests/test_cluster.py``
and ``benchmarks/soak_faults.py``; imports nothing of the rest of ``swifttrack``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from pathlib import Path
from typing import IO

#: Environment variable with the admin DSN of the test PostgreSQL.
PG_ENV = "SWIFTTRACK_TEST_PG"


def fresh_db(pg_url: str, prefix: str) -> str:
    """Create an empty database named ``<prefix>_<8 hex>``; return its DSN (password included).

    Args:
        pg_url: Admin DSN (SQLAlchemy form) of a role allowed to CREATE DATABASE.
        prefix: Start of the new database's name.
    """
    import psycopg
    from sqlalchemy.engine import make_url

    url = make_url(pg_url)
    name = f"{prefix}_{uuid.uuid4().hex[:8]}"
    libpq = url.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(libpq, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return url.set(database=name).render_as_string(hide_password=False)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 at the time of the call."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def worker_env(tracking_uri: str, **extra: str) -> dict[str, str]:
    """Environment of a sweep worker logging to ``tracking_uri``: no database password in it.

    The admin DSN and ``PGPASSWORD`` are removed; MLflow's own HTTP retries are kept short
    (a server restart is absorbed by the app's retries). ``extra`` entries are added last.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("PGPASSWORD", PG_ENV)}
    env.update(
        MLFLOW_TRACKING_URI=tracking_uri,
        MLFLOW_HTTP_REQUEST_MAX_RETRIES="2",
        MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR="1",
        **extra,
    )
    return env


class MlflowServer:
    """``mlflow server`` on 127.0.0.1 with a PostgreSQL store and proxied artifacts.

    Can be stopped and started again on the same port (the soak's restart).

    Args:
        db_url: DSN of the backend store's database, password included (see :func:`fresh_db`).
        root: Folder for the artifacts (``root/artifacts``) and the log ``mlflow_server.log``.
    """

    def __init__(self, db_url: str, root: Path) -> None:
        from sqlalchemy.engine import make_url

        url = make_url(db_url)
        self.store = url.set(password=None).render_as_string(hide_password=False)
        self.password = str(url.password)
        self.root = Path(root)
        self.log_path = self.root / "mlflow_server.log"
        self.port = free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self._log: IO[str] | None = None

    def _command(self) -> list[str]:
        return [
            str(Path(sys.executable).parent / "mlflow"),
            "server",
            # No password on the command line: libpq reads PGPASSWORD.
            "--backend-store-uri",
            self.store,
            "--artifacts-destination",
            str(self.root / "artifacts"),
            "--serve-artifacts",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--workers",
            "1",
        ]

    def start(self, timeout_s: float = 120) -> float:
        """Start the server and wait for ``/health``; return the seconds it took.

        Raises:
            RuntimeError: If the server exits or is not healthy within ``timeout_s`` (the
                message ends with the tail of its log).
        """
        t0 = time.monotonic()
        env = dict(os.environ, PGPASSWORD=self.password)
        env.pop("MLFLOW_TRACKING_URI", None)
        self._log = open(self.log_path, "a")  # noqa: SIM115 - closed by stop()
        self.proc = subprocess.Popen(
            self._command(),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        while time.monotonic() - t0 < timeout_s and self.proc.poll() is None:
            try:
                with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as resp:
                    if resp.status == 200:
                        return time.monotonic() - t0
            except OSError:
                time.sleep(0.3)
        self.stop()
        raise RuntimeError(
            f"mlflow server did not start; {self.log_path}:\n" + self.log_path.read_text()[-3000:]
        )

    def stop(self) -> None:
        """Stop the server (SIGTERM to its process group, SIGKILL after 20 s)."""
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
