"""Per-deployment Zenoh credentials: generated users and passwords, the router's files, client configs.

One directory holds everything (created ``0700``):

- ``users.txt``: the router's ``usrpwd`` dictionary, one ``user:password`` line per user;
- ``<user>.password``: each user's password alone (what ``--zenoh-password-file`` /
  ``$REFCART_ZENOH_PASSWORD_FILE`` read);
- ``<user>.json5``: a ready client configuration (endpoint and credentials) for stock Zenoh tools and
  zenoh-python, e.g. ``zenoh.Config.from_file("viewer.json5")``;
- ``router.json5`` (compose only): the ``zenohd`` configuration, with the ACL of :mod:`session.acl`;
- ``ros2-bridge.bridge.json5`` (compose only): the configuration of ``zenoh-bridge-ros2dds`` in the ``ros2``
  profile (client mode and credentials; the router endpoint comes from its ``-e`` flag).

``refcart up`` writes a fresh set (files ``0600``) under ``var/up-<port>/zenoh/`` at every start.  For
docker-compose, run ``python -m session.zsecrets compose`` once (see ``docs/deploy-compose.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from session.acl import Role, User, access_control, client_config, new_password, users_dictionary
from wire.keys import DEFAULT_PREFIX

__all__ = ["Credentials", "write_credentials", "up_users", "compose_users", "write_private", "dump_json5",
           "COMPOSE_SECRETS_DIR", "UP_SIM_ID", "COMPOSE_ROBOT_IDS", "COMPOSE_ROS2_ROBOTS",
           "compose_bridge_config", "main"]

DICTIONARY = "users.txt"
ROUTER_CONFIG = "router.json5"
#: where compose mounts the secrets inside the containers
COMPOSE_SECRETS_DIR = "/run/secrets"
#: batch sender id (``refcart sim --id``) of the one multi-cart simulator of ``refcart up``
UP_SIM_ID = "sim-up"
#: robot ids the compose sims may use (each names its cart ``sim-<hostname>``)
COMPOSE_ROBOT_IDS = ("sim-$*",)
#: the ``ros2`` profile: refcart robot id -> ROS namespace (as a key) of the rclpy robot behind the bridge
COMPOSE_ROS2_ROBOTS = {"cart7": "robot7"}
#: users of the ``ros2`` profile and the bridge's configuration file
ROS2_BRIDGE_USER = "ros2-bridge"
ROS2_ADAPTER_USER = "ros2-adapter"
BRIDGE_CONFIG = f"{ROS2_BRIDGE_USER}.bridge.json5"
#: file mode of compose secrets: the refcart image runs as uid 10001, not the host user, and reads them
#: through a bind mount; the directory itself stays 0700 on the host
COMPOSE_FILE_MODE = 0o644


def write_private(path: Path, text: str, mode: int = 0o600) -> Path:
    """Write ``text`` to ``path`` with permissions ``mode``, never readable by others in between."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, mode)
    os.replace(tmp, path)
    return path


def dump_json5(obj: Any, comment: str = "") -> str:
    """``obj`` as indented JSON (valid JSON5) after a ``//`` comment block."""
    head = "".join(f"// {line}\n".replace(" \n", "\n") for line in comment.splitlines())
    return head + json.dumps(obj, indent=2) + "\n"


@dataclass(frozen=True)
class Credentials:
    """A written credential set (see the module docstring for the files)."""

    directory: Path
    users: dict[str, User]

    @property
    def dictionary(self) -> Path:
        """The router's users dictionary."""
        return self.directory / DICTIONARY

    def password_file(self, name: str) -> Path:
        """The file holding the password of user ``name``."""
        return self.directory / f"{self.users[name].name}.password"

    def client_config_file(self, name: str) -> Path:
        """The ready client configuration of user ``name``."""
        return self.directory / f"{self.users[name].name}.json5"

    def child_env(self, name: str, env: dict[str, str]) -> dict[str, str]:
        """``env`` with the credentials of user ``name`` (user and password file, never the password)."""
        from session.zconf import CREDENTIAL_ENV, ENV_PASSWORD_FILE, ENV_USER

        out = {k: v for k, v in env.items() if k not in CREDENTIAL_ENV}
        out[ENV_USER] = name
        out[ENV_PASSWORD_FILE] = str(self.password_file(name).resolve())
        return out


def up_users(robots: Sequence[str], batch_senders: Sequence[str] = ()) -> list[User]:
    """The users of ``refcart up``: ``service``, ``tracker``, ``sim`` (robot, for ``robots``, publishing its
    pose batches as ``batch_senders``: ``refcart up`` gives :data:`UP_SIM_ID`), ``viewer``."""
    return [User("service", Role.SERVICE, new_password()),
            User("tracker", Role.TRACKER, new_password()),
            User("sim", Role.ROBOT, new_password(), tuple(robots), batch_senders=tuple(batch_senders)),
            User("viewer", Role.VIEWER, new_password())]


def compose_users(robot_ids: Sequence[str] = COMPOSE_ROBOT_IDS) -> list[User]:
    """The users of docker-compose: as :func:`up_users`, the sims sharing ``robot_ids`` patterns.

    Plus the ``ros2`` profile's ``ros2-bridge`` (the namespaces of :data:`COMPOSE_ROS2_ROBOTS` only) and
    ``ros2-adapter`` (a robot for its ids, plus those namespaces' ``cmd_vel``/``odom``).
    """
    nss = tuple(COMPOSE_ROS2_ROBOTS.values())
    return [*up_users(robot_ids),
            User(ROS2_BRIDGE_USER, Role.ROS2_BRIDGE, new_password(), ros_namespaces=nss),
            User(ROS2_ADAPTER_USER, Role.ROS2_ADAPTER, new_password(), tuple(COMPOSE_ROS2_ROBOTS), nss)]


def compose_bridge_config(bridge: User) -> dict[str, Any]:
    """``zenoh-bridge-ros2dds``'s configuration: client of zenohd as ``bridge``, routing its namespaces only.

    The endpoint is not in it (the bridge's ``-e tcp/zenohd:7447``); the ``ros2dds`` plugin routes the
    publishers and subscribers under the user's ROS namespaces only (its ``allow`` regexes), so it never
    tries to put what the router would drop (``/rosout``, ``/parameter_events``).
    """
    regexes = [f"/{ns}/.*" for ns in bridge.ros_namespaces]
    return {"mode": "client", "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": bridge.name, "password": bridge.password}}},
            "plugins": {"ros2dds": {"allow": {"publishers": regexes, "subscribers": regexes}}}}


def write_credentials(directory: str | os.PathLike[str], users: Iterable[User], client_endpoint: str,
                      mode: int = 0o600) -> Credentials:
    """Write the dictionary, password files and client configs of ``users`` into ``directory``.

    Parameters
    ----------
    directory : path
        Created (with parents) if missing and set to ``0700``.
    users : iterable of User
    client_endpoint : str
        The router endpoint the client configs connect to.
    mode : int
        Permissions of the files written.

    Returns
    -------
    Credentials
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    users = {u.name: u for u in users}
    write_private(d / DICTIONARY, users_dictionary(users.values()), mode)
    creds = Credentials(d, users)
    for name, u in users.items():
        write_private(creds.password_file(name), u.password + "\n", mode)
        write_private(creds.client_config_file(name), dump_json5(
            client_config(client_endpoint, u),
            f"Zenoh client config of user {name!r} (role {u.role.value}), generated by session.zsecrets.\n"
            "Use: zenoh.Config.from_file(THIS_FILE), or a stock tool's -c/--config THIS_FILE."), mode)
    return creds


def compose_router_config(users: Iterable[User], prefix: str = DEFAULT_PREFIX,
                          secrets_dir: str = COMPOSE_SECRETS_DIR) -> dict[str, Any]:
    """The ``zenohd`` configuration of docker-compose: TCP, no multicast, usrpwd and the ACL."""
    return {"mode": "router", "listen": {"endpoints": ["tcp/0.0.0.0:7447"]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"dictionary_file": f"{secrets_dir}/zenoh-users"}}},
            "access_control": access_control(users, prefix)}


def main(argv: list[str] | None = None) -> int:
    """``python -m session.zsecrets compose --out DIR``: write the docker-compose secrets."""
    p = argparse.ArgumentParser(prog="python -m session.zsecrets", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("compose", help="users, passwords, zenohd and client configs for docker-compose")
    c.add_argument("--out", default="var/compose-zenoh", help="directory (default var/compose-zenoh)")
    c.add_argument("--prefix", default=os.environ.get("REFCART_PREFIX", DEFAULT_PREFIX))
    c.add_argument("--robot-ids", action="append", default=None, metavar="IDS",
                   help="robot ids (zenoh $* allowed) the sims may use (default sim-$*; repeatable)")
    c.add_argument("--client-endpoint", default="tcp/127.0.0.1:7447",
                   help="endpoint in the client configs, as seen from the host (default tcp/127.0.0.1:7447)")
    c.add_argument("--secrets-dir", default=COMPOSE_SECRETS_DIR, help=argparse.SUPPRESS)
    c.add_argument("--rotate", action="store_true", help="replace existing credentials")
    args = p.parse_args(argv)
    out = Path(args.out)
    if (out / DICTIONARY).exists() and not args.rotate:
        print(f"session.zsecrets: {out / DICTIONARY} exists (use --rotate to replace the credentials)",
              file=sys.stderr)
        return 1
    try:
        users = compose_users(tuple(args.robot_ids or COMPOSE_ROBOT_IDS))
        creds = write_credentials(out, users, args.client_endpoint, COMPOSE_FILE_MODE)
        write_private(out / ROUTER_CONFIG, dump_json5(
            compose_router_config(users, args.prefix, args.secrets_dir),
            "zenohd configuration of docker-compose (generated by python -m session.zsecrets compose).\n"
            "Every session authenticates (usrpwd); access_control allows each role only what it needs."),
            COMPOSE_FILE_MODE)
        write_private(out / BRIDGE_CONFIG, dump_json5(
            compose_bridge_config(creds.users[ROS2_BRIDGE_USER]),
            "zenoh-bridge-ros2dds configuration of the docker-compose ros2 profile (generated by\n"
            "python -m session.zsecrets compose); holds the bridge's password."), COMPOSE_FILE_MODE)
    except (ValueError, OSError) as exc:
        print(f"session.zsecrets: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}/: {DICTIONARY}, {ROUTER_CONFIG}, {BRIDGE_CONFIG}, "
          + ", ".join(f"{n}.password" for n in creds.users) + ", viewer.json5 (and one .json5 per user)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
