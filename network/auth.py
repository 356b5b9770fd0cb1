"""Per-run credentials: who may open a Zenoh session with the run's processes.

Every session of a run (the orchestrator's and every peer's) uses Zenoh's user/password
authentication (``transport/auth/usrpwd``): it presents the run's user and password when it
opens a link, and it accepts a link only from a session presenting a pair listed in its
``dictionary_file``. A session without the pair (an outsider on the host or the network)
is refused while the link is being established, before it can publish, subscribe, query or
answer a query, so nothing it says reaches the run. Zenoh checks the pair once per link, at
open time (a challenge on a nonce: the password does not travel); messages are not
authenticated one by one, so the 1 kHz state traffic costs the same.

One file holds the pair, in the dictionary's own format (one line ``user:password``), so
the same file is both this process's credentials and the dictionary it checks others
against. The orchestrator writes it per run with mode 0600 (:func:`write_file`) and hands
its *path* to the peers it launches (``peer --credentials PATH``): the secret never appears
on a command line, where ``ps`` would show it. A peer started by hand on another host
needs a copy of the file (docs/distributed.md).

What it does not do: encrypt the traffic (usrpwd authenticates; TLS would encrypt: Zenoh's
``tls/`` endpoints and ``transport/link/tls`` options can be added through the config's
``zenoh.options``), nor tell one of the run's own processes from another: every process
holds the same pair. A process given the file is trusted; what such a process could still
get wrong is caught by the verdict (every step, the reference, the replay, the digest).
"""

from __future__ import annotations

import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# How a run's sessions trust each other (config ``security.mode``): ``tls`` every process its own
# certificate (network.identity) and Zenoh's access control on it (network.access); ``usrpwd``
# one user/password pair for the whole run (this module); ``none`` an open run, as Zenoh's default.
SECURITY_MODES = ("tls", "usrpwd", "none")
# A run whose every process is on this machine: ``usrpwd``. On the loopback, where nobody can
# listen in, TLS's encryption costs lockstep 11 % of its speed (0.89, 0.84-0.90, N = 3) and a
# realtime step 7 % more CPU (benchmarks/bench_security.py, docs/distributed.md); every other run: ``tls``.
LOOPBACK_SECURITY = "usrpwd"
USER = "haptic"  # one user per run; the password is what is secret
FILE_NAME = "credentials"  # in the run's folder
CREDENTIALS_ENV = "HAPTIC_CREDENTIALS"  # a launcher hands a peer the file's path in this variable
_PASSWORD_BYTES = 24


class CredentialsError(ValueError):
    """A credentials file that cannot be used (missing, unreadable, open to others, malformed)."""


@dataclass(frozen=True)
class Credentials:
    """The run's user and password (``repr`` hides the password)."""

    user: str
    password: str

    def __repr__(self) -> str:
        return f"Credentials(user={self.user!r}, password=<hidden>)"


def generate() -> Credentials:
    """A fresh pair for one run: the password is 24 random bytes, URL-safe base64 (no ':')."""
    return Credentials(USER, secrets.token_urlsafe(_PASSWORD_BYTES))


def write_secret(path: str | Path, text: str) -> Path:
    """Write ``text`` to a new file ``path``, readable and writable by its owner only (0600).

    The file is created with that mode (never wider, not even for a moment) and must not
    exist yet (O_EXCL: nobody can have planted it or opened it before). OSError if it
    cannot be written.
    """
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)  # the umask can only narrow the mode; this states it
        os.write(fd, text.encode())
        os.fsync(fd)
    except OSError:
        os.close(fd)
        p.unlink(missing_ok=True)
        raise
    os.close(fd)
    return p


def read_secret(path: str | Path) -> str:
    """The text of secret file ``path``; CredentialsError (one line) if it is missing, not text, or
    open to other users (like ssh, a secret readable by others is refused: ``chmod 600``)."""
    p = Path(path)
    try:
        st = os.stat(p)
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise CredentialsError(f"{p}: cannot read it ({exc.strerror or type(exc).__name__})") from None
    except UnicodeDecodeError:
        raise CredentialsError(f"{p}: not a credentials file (not text)") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CredentialsError(f"{p}: readable by other users (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    return text


def write_file(creds: Credentials, path: str | Path) -> Path:
    """Write ``creds`` to a new file ``path``, mode 0600 (:func:`write_secret`)."""
    return write_secret(path, f"{creds.user}:{creds.password}\n")


def read_file(path: str | Path) -> Credentials:
    """The pair in ``path``; CredentialsError (one line) if the file is missing, open to
    other users, or not one ``user:password`` line."""
    return parse(read_secret(path), str(path))


def parse(text: str, where: str) -> Credentials:
    """The pair in ``text`` (the content of file ``where``); CredentialsError unless one line ``user:password``."""
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) != 1 or ":" not in lines[0]:
        raise CredentialsError(f"{where}: not a credentials file (expected one line user:password)")
    user, _, password = lines[0].partition(":")
    if not user or not password:
        raise CredentialsError(f"{where}: not a credentials file (empty user or password)")
    return Credentials(user, password)


def session_options(creds: Credentials, dictionary_file: str | Path) -> dict[str, Any]:
    """The Zenoh config entries (slash paths) that make a session present ``creds`` and accept
    only sessions presenting a pair in ``dictionary_file`` (the credentials file itself)."""
    return {
        "transport/auth/usrpwd": {
            "user": creds.user,
            "password": creds.password,
            "dictionary_file": str(Path(dictionary_file).resolve()),
        }
    }
