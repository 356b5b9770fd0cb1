"""`orchestrator device check TARGET`: read a device for a few seconds, then push it gently (peer.device.check).
`orchestrator device force RUN_DIR --user I`: the human force a recorded run's device motion implies, as a
CSV a ``force: {kind: csv}`` profile plays (orchestrator.analysis.human_force).

TARGET is a driver's name (``fake``, ``touch``, ``forcedimension``, an installed one, or
``package.module:ATTRIBUTE``; its keys with ``--option KEY=VALUE``), or a config whose
``users[--user].device`` names one.
"""

from __future__ import annotations

import yaml

from haptic_coop.orchestrator.cli.common import load_config, print_json, print_table, quiet
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.schema import DeviceOverride
from haptic_coop.peer.device.check import check
from haptic_coop.peer.device.driver import MODEL, DeviceError
from haptic_coop.peer.device.safety import from_config
from haptic_coop.peer.model.params import device_driver


def _device(args) -> tuple[dict, float]:
    """(the users[i].device section to check, the loop rate [Hz])."""
    if args.target.endswith((".yaml", ".yml")):
        cfg = load_config(argparse_like(args.target, args.overrides))
        users = cfg["users"]
        if not 0 <= args.user < len(users):
            raise ConfigError(f"--user: the config has users 0 … {len(users) - 1}, got {args.user}")
        if device_driver(users[args.user]) == MODEL:
            raise ConfigError(f"--user: users[{args.user}] has the model's device; nothing to check")
        return users[args.user]["device"], float(cfg["rate_hz"])
    given: dict = {"driver": args.target}
    for item in args.options:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--option: expected KEY=VALUE, got {item!r}")
        where = given if key in DeviceOverride.model_fields else given.setdefault("options", {})
        where[key] = yaml.safe_load(value)
    try:
        return DeviceOverride.model_validate(given).model_dump(), args.rate_hz
    except ValueError as exc:
        raise ConfigError(f"--option: {str(exc).splitlines()[-1].strip()}") from None


class argparse_like:
    """The two attributes load_config reads."""

    def __init__(self, config: str, overrides: list[str]):
        self.config, self.overrides = config, overrides


def command(args) -> int:
    if args.action == "force":
        return force(args)
    device, rate_hz = _device(args)
    try:
        result = check(
            from_config(device, rate_hz=rate_hz, user=args.user),
            seconds=args.seconds,
            force_n=args.force_n,
            rate_hz=rate_hz,
        )
    except DeviceError as exc:
        raise ConfigError(str(exc)) from None
    if args.json:
        print_json(result.as_dict())
    elif not quiet(args):
        from rich.table import Table

        table = Table(title=f"device check: {device['driver']}")
        table.add_column("quantity")
        table.add_column("value", justify="right")
        for key, value in result.as_dict().items():
            table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
        print_table(table)
    return 0


def force(args) -> int:
    """The CSV of ``device force``: ``t_s,force_n`` per update of the user's recorded device."""
    import json
    from pathlib import Path

    import numpy as np

    from haptic_coop.orchestrator.analysis.human_force import estimated_human_force
    from haptic_coop.orchestrator.analysis.reference import Trace
    from haptic_coop.orchestrator.report.traces import read_npz

    run = Path(args.run)
    try:
        cfg = json.loads((run / "summary.json").read_text())["config"]
        trace = Trace(**read_npz(run / "trace.npz"))
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"{run}: not a saved run with summary.json and trace.npz ({exc})") from None
    if not 0 <= args.user < trace.n_users:
        raise ConfigError(f"--user: {run} has users 0 … {trace.n_users - 1}, got {args.user}")
    t, f_h = estimated_human_force(cfg, trace, args.user, mass_kg=args.mass_kg, damping=args.damping)
    out = Path(args.out) if args.out else run / f"force-{args.user}.csv"
    np.savetxt(out, np.column_stack([t, f_h]), delimiter=",", header="t_s,force_n", comments="", fmt="%.17g")
    if args.json:
        print_json({"path": str(out), "updates": len(f_h)})
    elif not quiet(args):
        print(f"{out}: F_h of {len(f_h)} updates (users[i].force: {{kind: csv, path: {out}}})")
    return 0
