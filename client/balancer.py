"""Run the compose file's load balancer natively: Debian's nginx with ``docker/nginx/graspd.conf.template``.

The same template serves ``docker/compose.yaml`` (the nginx image fills the
``${...}`` placeholders from its environment, upstreams by service name) and
this module (upstreams on loopback), so the tests and ``graspd bench load``
exercise exactly the balancer configuration the compose file runs.

``with NativeBalancer(tmp, rest=["127.0.0.1:8001", ...], grpc=["127.0.0.1:50052", ...]) as lb:``
-> ``lb.http_url``, ``lb.grpc_target``. nginx runs in the foreground
(``daemon off``) with its own prefix, pid file, temp folders and logs under
``tmp``; no root needed.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
TEMPLATE = REPO_ROOT / "docker" / "nginx" / "graspd.conf.template"
# Passive health checks (open-source nginx has no active ones): a peer that fails once is
# skipped for FAIL_TIMEOUT_S, then tried again.
MAX_FAILS = 1
FAIL_TIMEOUT_S = 5


def server_lines(addresses: list[str]) -> str:
    return " ".join(f"server {address} max_fails={MAX_FAILS} fail_timeout={FAIL_TIMEOUT_S}s;" for address in addresses)


def render(template: str, values: dict[str, str]) -> str:
    """``${NAME}`` -> ``values[NAME]``, like the nginx image's envsubst: only the names given; nginx's own
    ``$vars`` stay."""

    def substitute(match: re.Match) -> str:
        name = match.group(1)
        return values[name] if name in values else match.group(0)

    rendered = re.sub(r"\$\{([A-Z_][A-Z0-9_]*)\}", substitute, template)
    left = re.findall(r"\$\{([A-Z_][A-Z0-9_]*)\}", rendered)
    if left:
        raise KeyError(f"template placeholders without a value: {sorted(set(left))}")
    return rendered


def nginx_binary() -> str:
    for candidate in (shutil.which("nginx"), "/usr/sbin/nginx"):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    raise FileNotFoundError("nginx not found: scripts/bootstrap.sh dev installs Debian's nginx-light")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class NativeBalancer:
    def __init__(
        self,
        folder: Path,
        *,
        rest: list[str],
        grpc: list[str],
        rest_port: int | None = None,
        grpc_port: int | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.rest_port = rest_port or _free_port()
        self.grpc_port = grpc_port or _free_port()
        self.http_url = f"http://127.0.0.1:{self.rest_port}"
        self.grpc_target = f"127.0.0.1:{self.grpc_port}"
        self.rest, self.grpc = list(rest), list(grpc)
        self.process: subprocess.Popen | None = None
        self.access_log = self.folder / "access.log"
        self.error_log = self.folder / "error.log"

    def site_conf(self) -> str:
        return render(
            TEMPLATE.read_text(),
            {
                "GRASPD_REST_SERVERS": server_lines(self.rest),
                "GRASPD_GRPC_SERVERS": server_lines(self.grpc),
                "NGINX_REST_LISTEN": f"127.0.0.1:{self.rest_port}",
                "NGINX_GRPC_LISTEN": f"127.0.0.1:{self.grpc_port}",
                "NGINX_ACCESS_LOG": str(self.access_log),
            },
        )

    def write_config(self) -> Path:
        """nginx.conf (main context: pid, logs, temp paths in ``folder``) including the rendered site file."""
        self.folder.mkdir(parents=True, exist_ok=True)
        for name in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"):
            (self.folder / "tmp" / name).mkdir(parents=True, exist_ok=True)
        site = self.folder / "graspd.conf"
        site.write_text(self.site_conf())
        tmp = self.folder / "tmp"
        # As root nginx's workers would switch to "nobody", who cannot enter a private temp folder: stay the caller.
        user = "user root root;\n" if os.geteuid() == 0 else ""
        main = f"""{user}worker_processes 1;
pid {self.folder / "nginx.pid"};
error_log {self.error_log} notice;
events {{ worker_connections 1024; }}
http {{
    client_body_temp_path {tmp / "client_body"};
    proxy_temp_path {tmp / "proxy"};
    fastcgi_temp_path {tmp / "fastcgi"};
    uwsgi_temp_path {tmp / "uwsgi"};
    scgi_temp_path {tmp / "scgi"};
    include {site};
}}
"""
        conf = self.folder / "nginx.conf"
        conf.write_text(main)
        return conf

    def check(self) -> None:
        conf = self.write_config()
        result = subprocess.run(
            [nginx_binary(), "-t", "-p", str(self.folder), "-c", str(conf)], capture_output=True, text=True, timeout=30
        )
        if result.returncode != 0:
            raise RuntimeError(f"nginx -t failed:\n{result.stderr}")

    def start(self, timeout_s: float = 15.0) -> NativeBalancer:
        self.check()
        conf = self.folder / "nginx.conf"
        # nginx keeps its own copy of the stderr file: the parent's closes once it has started.
        with open(self.folder / "nginx.stderr", "wb") as stderr:
            self.process = subprocess.Popen(
                [nginx_binary(), "-p", str(self.folder), "-c", str(conf), "-g", "daemon off;"],
                stdout=subprocess.DEVNULL,
                stderr=stderr,
            )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"nginx exited with {self.process.returncode}: {self.log()}")
            try:
                for port in (self.rest_port, self.grpc_port):
                    socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise TimeoutError(f"nginx not listening after {timeout_s} s: {self.log()}")

    def log(self) -> str:
        parts = [
            p.read_text(errors="replace")[-3000:] for p in (self.error_log, self.folder / "nginx.stderr") if p.exists()
        ]
        return "\n".join(parts)

    def stop(self) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.terminate()  # nginx: SIGTERM = fast shutdown
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5)

    def __enter__(self) -> NativeBalancer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
