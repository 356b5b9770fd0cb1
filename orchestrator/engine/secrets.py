"""A run's secrets on disk: the file each of its processes is handed to open its Zenoh session.

By the config's ``security.mode`` (network.auth.SECURITY_MODES):

* ``usrpwd``: one file, ``credentials`` (the run's user/password, network.auth), the same
  for the orchestrator, every peer and an observer;
* ``tls``: a folder ``identity/`` (mode 0700) with one identity per process
  (network.identity): ``orchestrator.json``, ``peer-<i>.json`` / ``server-<i>.json``, and
  ``observer.json`` (read-only, for a lab's own observer). Each holds that process's key
  only; the authority's key stays in this process's memory and goes with it;
* ``none``: nothing.

They go into the run's folder if it can be written there, else into a private temporary
folder (mode 0700); :meth:`RunSecrets.remove` deletes them (and that folder), and the
janitor (orchestrator.engine.janitor) does if this process is killed.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Sequence

from haptic_coop.network import access, auth, identity

__all__ = ["IDENTITY_DIR", "RunSecrets"]

IDENTITY_DIR = "identity"  # in the run's folder, in tls mode


class RunSecrets:
    """The secret files of run ``run_id``: ``nodes`` are the common names of its nodes in index
    order (network.identity.node_name), ``addresses`` the addresses each was planned on and
    ``orchestrator_addresses`` the orchestrator's (the certificates' subject alternative names).
    OSError if nothing can be written."""

    def __init__(
        self,
        *,
        mode: str,
        run_id: str,
        run_dir: Path | None,
        nodes: Sequence[str],
        addresses: Sequence[Sequence[str]] = (),
        orchestrator_addresses: Sequence[str] = (),
    ):
        self.mode = mode
        self.tmp_dir: Path | None = None
        self.removable: list[Path] = []  # what remove() (or the janitor) deletes
        self.node_files: list[Path | None] = [None] * len(nodes)
        self.orchestrator_file: Path | None = None
        self.observer_file: Path | None = None  # what an observer is told to use (the run's header line)
        if mode == "none":
            return
        try:
            self._write(self._home(run_dir), run_id, nodes, addresses, orchestrator_addresses)
        except OSError:
            self.remove()
            self.removable = []
            self.tmp_dir = Path(tempfile.mkdtemp(prefix="haptic-run-"))
            self._write(self.tmp_dir, run_id, nodes, addresses, orchestrator_addresses)

    @staticmethod
    def _home(run_dir: Path | None) -> Path:
        if run_dir is None:
            raise OSError("no run folder")
        run_dir.mkdir(parents=True, exist_ok=True)
        return run_dir

    def _write(
        self,
        home: Path,
        run_id: str,
        nodes: Sequence[str],
        addresses: Sequence[Sequence[str]],
        orchestrator_addresses: Sequence[str],
    ) -> None:
        if self.mode == "usrpwd":
            path = home / auth.FILE_NAME
            path.unlink(missing_ok=True)  # a previous run's, in the same --out
            self.removable.append(path)
            auth.write_file(auth.generate(), path)
            self.orchestrator_file = self.observer_file = path
            self.node_files = [path] * len(nodes)
            return
        folder = home / IDENTITY_DIR
        shutil.rmtree(folder, ignore_errors=True)  # a previous run's, in the same --out
        self.removable.append(folder)
        folder.mkdir(mode=0o700)
        authority = identity.Authority.create(run_id=run_id)
        policy = access.policy(run_id, nodes)

        def issue(name: str, where: Sequence[str]) -> Path:
            ident = authority.issue(name, addresses=where, access_control=policy)
            return identity.write_file(ident, folder / f"{name}.json")

        self.orchestrator_file = issue(identity.ORCHESTRATOR, orchestrator_addresses)
        self.observer_file = issue(identity.OBSERVER, ())
        self.node_files = [issue(name, addresses[i] if i < len(addresses) else ()) for i, name in enumerate(nodes)]

    def handover(self, index: int) -> dict[str, str] | None:
        """What a launcher hands node ``index`` (orchestrator.engine.launch.PeerPlan): its file's path,
        and its content for a launcher that must carry it (ssh); None in mode ``none``."""
        path = self.node_files[index]
        return None if path is None else {"path": str(path), "text": path.read_text()}

    def remove(self) -> None:
        for p in self.removable:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                try:
                    p.unlink(missing_ok=True)
                except OSError:
                    pass
        if self.tmp_dir is not None:
            shutil.rmtree(self.tmp_dir, ignore_errors=True)

    def janitor_paths(self) -> list[Path]:
        return [*self.removable, *([self.tmp_dir] if self.tmp_dir else [])]
