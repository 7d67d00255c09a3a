"""What a client needs to reach a guarded graspd: an API key and TLS files, declared once for every command.

``Credentials(api_key, tls_ca, tls_cert, tls_key)`` holds them; ``client_kwargs()``
is what ``PlanningClient``, ``GrpcClient`` and ``RestClient`` take, ``check()``
reads every file up front so a wrong path or a certificate without its key is one
clear error before any connection. ``add_arguments(parser)`` declares
``--api-key``, ``--tls-ca``, ``--tls-cert`` and ``--tls-key`` on a command's parser
and ``from_arguments(args)`` reads them back (the key from ``$GRASPD_API_KEY``
when the flag is not given: a flag shows in ``ps`` and the shell's history, the
environment does not). ``describe_failure`` turns a refused plan into one line
that says which of them to look at, and ``fail`` prints it as the commands do.

TLS is on when ``tls_ca`` (the CA that signed the server certificate) or a client
certificate is given: without ``tls_ca`` the system's trust store checks the server.
"""

from __future__ import annotations

import argparse
import os
import ssl
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TypedDict

from client.graspd_client import PlanError

API_KEY_ENV = "GRASPD_API_KEY"

# field -> the command-line flag that sets it (for messages that name both)
FLAGS = {"api_key": "--api-key", "tls_ca": "--tls-ca", "tls_cert": "--tls-cert", "tls_key": "--tls-key"}


class TlsFiles(TypedDict):
    tls_ca: str | None
    tls_cert: str | None
    tls_key: str | None


class ClientKwargs(TlsFiles):
    api_key: str | None


class CredentialsError(ValueError):
    """A credential the client cannot use (a file missing, not PEM, a certificate without its key)."""


@dataclass(frozen=True)
class Credentials:
    """An API key (sent as ``x-api-key``) and PEM file paths; ``repr`` leaves the key out."""

    api_key: str | None = field(default=None, repr=False)
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None

    @property
    def tls(self) -> bool:
        return self.tls_ca is not None or self.tls_cert is not None

    def tls_files(self) -> TlsFiles:
        """``tls_ca``, ``tls_cert``, ``tls_key``: as ``LocalServer`` and ``ssl_context`` take them."""
        return {"tls_ca": self.tls_ca, "tls_cert": self.tls_cert, "tls_key": self.tls_key}

    def client_kwargs(self) -> ClientKwargs:
        """The keyword arguments of ``GrpcClient`` / ``RestClient`` / ``PlanningClient``."""
        return {"api_key": self.api_key, **self.tls_files()}

    def rest_url(self, url: str) -> str:
        """``url``, on ``https://`` when TLS files are given: they are never sent over plain HTTP."""
        return "https://" + url.removeprefix("http://") if self.tls and url.startswith("http://") else url

    def check(self) -> Credentials:
        """Raise ``CredentialsError`` unless every file is readable PEM the TLS stack accepts; returns self."""
        if self.api_key is not None and (not self.api_key or any(c.isspace() for c in self.api_key)):
            raise CredentialsError(f"api_key ({FLAGS['api_key']}): must be non-empty and contain no whitespace")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise CredentialsError(f"tls_cert and tls_key ({FLAGS['tls_cert']}, {FLAGS['tls_key']}) go together")
        for name, path in (("tls_ca", self.tls_ca), ("tls_cert", self.tls_cert), ("tls_key", self.tls_key)):
            if path is not None:
                _check_readable(name, path)
        try:
            context = ssl.create_default_context(cafile=self.tls_ca)
        except ssl.SSLError as exc:
            raise CredentialsError(
                f"tls_ca ({FLAGS['tls_ca']}) {self.tls_ca!r}: not a PEM CA certificate ({exc})"
            ) from None
        if self.tls_cert is not None:
            try:
                context.load_cert_chain(self.tls_cert, self.tls_key)
            except ssl.SSLError as exc:
                raise CredentialsError(
                    f"tls_cert / tls_key ({FLAGS['tls_cert']} {self.tls_cert!r}, {FLAGS['tls_key']} {self.tls_key!r}): "
                    f"not a PEM certificate and its private key ({exc})"
                ) from None
        return self


def _check_readable(name: str, path: str) -> None:
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise CredentialsError(f"{name} ({FLAGS[name]}): cannot read {path!r}: {exc.strerror}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--api-key``, ``--tls-ca``, ``--tls-cert``, ``--tls-key`` in a "server credentials" group."""
    group = parser.add_argument_group("server credentials (when the server has API keys or TLS on)")
    group.add_argument(
        "--api-key",
        default=None,
        help=f"API key, sent as x-api-key (default ${API_KEY_ENV}, which keeps it out of ps and the shell history)",
    )
    group.add_argument(
        "--tls-ca",
        default=None,
        metavar="PEM",
        help="CA certificate that signed the server's certificate: TLS on (gRPC and https://)",
    )
    group.add_argument(
        "--tls-cert",
        default=None,
        metavar="PEM",
        help="client certificate, for a server that requires one (mutual TLS)",
    )
    group.add_argument("--tls-key", default=None, metavar="PEM", help="private key of --tls-cert")


def from_arguments(args: argparse.Namespace, environ: Mapping[str, str] | None = None) -> Credentials:
    """The credentials ``add_arguments`` declared, checked (``CredentialsError``); an empty key = none."""
    env = os.environ if environ is None else environ
    api_key = args.api_key if args.api_key is not None else env.get(API_KEY_ENV)
    return Credentials(api_key or None, args.tls_ca, args.tls_cert, args.tls_key).check()


def fail(prog: str, message: str, code: int) -> int:
    """A client command's failure: one line on stderr, ``prog: message``, not wrapped to the
    terminal's width (so it greps and logs whole); returns ``code``, the exit status."""
    print(f"{prog}: {message}", file=sys.stderr)
    return code


def describe_failure(error: PlanError, credentials: Credentials) -> str:
    """One line: the error as the server (or the connection) gave it, and which credential to look at."""
    text = " ".join(str(error).split())
    detail = error.message.lower()
    if error.code in ("UNAUTHENTICATED", "PERMISSION_DENIED"):
        if credentials.api_key is None:
            return f"{text} (no API key given: pass --api-key or set ${API_KEY_ENV})"
        return f"{text} (the server refused the API key given)"
    if error.code != "UNAVAILABLE":
        return text
    if "wrong_version_number" in detail or "wrong version number" in detail:
        return f"{text} (TLS failed: the server does not answer in TLS; drop --tls-* or use its TLS port)"
    if "certificate_verify_failed" in detail or "certificate verify failed" in detail:
        if credentials.tls_ca is None:
            return (
                f"{text} (TLS failed: the system's CAs do not trust the server: pass --tls-ca, the CA that signed it)"
            )
        return f"{text} (TLS failed: --tls-ca is not the CA that signed the server's certificate)"
    if any(marker in detail for marker in ("handshake", "ssl", "tls")):
        return f"{text} (TLS failed: check --tls-ca, --tls-cert and --tls-key)"
    if any(marker in detail for marker in ("socket closed", "disconnected", "connection reset")):
        if not credentials.tls:
            return f"{text} (the server closed the connection: if it serves TLS, pass --tls-ca)"
        if credentials.tls_cert is None:
            return (
                f"{text} (the server closed the connection: if it requires a client certificate, "
                "pass --tls-cert and --tls-key)"
            )
    return text
