"""The MQTT broker of ``refcart up --vda5050``: a mosquitto bound to ``--mqtt-listen``, its users,
generated passwords and per-vehicle ACL, written under ``var/up-<port>/mqtt/``.

Users (unless ``--insecure``, which allows anonymous clients with no ACL):

- ``master``: the master control's login; publishes ``order`` and ``instantActions`` of every vehicle and
  reads every topic under ``INTERFACE/v2/MANUFACTURER/``;
- ``vda-<serial>``, one per vehicle (the adapter logs each vehicle in as its own user): publishes only
  its ``state``, ``visualization``, ``connection`` (its last will included) and ``factsheet``, and reads
  only its ``order`` and ``instantActions``.

Passwords are fresh at every start (``secrets.token_urlsafe``), written ``0600`` and hashed in place by
``mosquitto_passwd -U`` (never on a command line); the adapter gets its logins through a ``0600`` JSON file
named in ``REFCART_MQTT_CREDENTIALS``.
"""

from __future__ import annotations

import json
import os
import pwd
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Broker", "MasterLogin", "mosquitto_binary", "write_broker"]

MASTER_USER = "master"


def mosquitto_binary() -> str:
    """The mosquitto executable (raises RuntimeError naming the Debian package when missing)."""
    found = shutil.which("mosquitto")
    if found is None and os.path.exists("/usr/sbin/mosquitto"):  # Debian's, off a user's PATH
        found = "/usr/sbin/mosquitto"
    if found is None:
        raise RuntimeError("mosquitto is not installed (Debian: apt-get install mosquitto)")
    return found


@dataclass(frozen=True)
class MasterLogin:
    username: str | None
    password: str | None


@dataclass(frozen=True)
class Broker:
    """What :func:`write_broker` wrote: the config, the adapter's credential file, the master's login."""

    config: Path
    credentials: Path | None  # serial -> [user, password], for the adapter
    master: MasterLogin


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def write_broker(directory: Path, listen: str, serials: list[str], interface: str, manufacturer: str,
                 insecure: bool) -> Broker:
    """Write mosquitto's config (and, unless ``insecure``, its password and ACL files) for ``listen``
    (``HOST:PORT``) into ``directory``."""
    host, _, port = listen.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--mqtt-listen {listen!r} is not HOST:PORT")
    directory.mkdir(parents=True, exist_ok=True)
    # mosquitto started as root drops to the ``mosquitto`` user, who can read neither the 0600 files of the
    # user running ``refcart up`` nor reach a private directory: it stays the user that started it
    run_as = [f"user {pwd.getpwuid(os.geteuid()).pw_name}"] if os.geteuid() == 0 else []
    lines = [*run_as, f"listener {int(port)} {host}", "persistence false", "log_dest stdout",
             "log_type error", "log_type warning", "log_type notice", "max_packet_size 2097152"]
    if insecure:
        conf = directory / "mosquitto.conf"
        conf.write_text("\n".join([*lines, "allow_anonymous true"]) + "\n")
        return Broker(conf, None, MasterLogin(None, None))
    base = f"{interface}/v2/{manufacturer}"
    logins = {s: (f"vda-{s}", secrets.token_urlsafe(18)) for s in serials}
    master = MasterLogin(MASTER_USER, secrets.token_urlsafe(18))
    passwd = directory / "passwd"
    _private(passwd, "".join(f"{u}:{p}\n" for u, p in [(master.username, master.password), *logins.values()]))
    subprocess.run(["mosquitto_passwd", "-U", str(passwd)], check=True, capture_output=True, timeout=30)
    acl = [f"user {MASTER_USER}", f"topic read {base}/#", f"topic write {base}/+/order",
           f"topic write {base}/+/instantActions", ""]
    for s, (user, _) in logins.items():
        acl += [f"user {user}"]
        acl += [f"topic write {base}/{s}/{t}" for t in ("state", "visualization", "connection", "factsheet")]
        acl += [f"topic read {base}/{s}/{t}" for t in ("order", "instantActions")] + [""]
    aclfile = directory / "acl"
    _private(aclfile, "\n".join(acl))
    conf = directory / "mosquitto.conf"
    conf.write_text("\n".join([*lines, "allow_anonymous false", f"password_file {passwd.resolve()}",
                               f"acl_file {aclfile.resolve()}"]) + "\n")
    creds = directory / "vehicles.json"
    _private(creds, json.dumps({s: list(v) for s, v in logins.items()}))
    return Broker(conf, creds, master)
