"""Who can reach the graph: the discovery defaults and the DDS security check every process of
the package applies before ``rclpy.init`` (docs/security.md).

Discovery. Jazzy's default range is ``SUBNET``: a node announces itself by multicast on every
interface and answers any host of the subnet on its domain id. Unless the user chose a range
(``ROS_AUTOMATIC_DISCOVERY_RANGE``), :func:`confine_discovery` sets ``LOCALHOST``: the node
sends its announcements to this host only and joins no multicast group. Static peers
(``ROS_STATIC_PEERS``) are still contacted under ``LOCALHOST`` (Jazzy reaches them whatever
the range, except ``OFF``), so a user who lists peers gets those peers and this host, not the
subnet. ``LOCALHOST`` is not a firewall: Fast DDS still binds its unicast ports on every
interface, and a host that knows the address and the domain id can reach the node by listing
it as a static peer.

Security. Under ``ROS_SECURITY_ENABLE=true`` rcl looks up the process's enclave in
``ROS_SECURITY_KEYSTORE`` and hands its certificates to the middleware. The Fast DDS of the
PyPI wheels is built without the DDS security plugins: it refuses to create a participant as
soon as it is given an enclave, whatever the strategy, and under ``Enforce`` without a
keystore rcl fails with "error not set". :func:`check_security` finds out beforehand with a
probe (a node in a throwaway context given an empty enclave under ``Permissive``: a middleware
with the plugins then runs it unsecured, one without refuses) and turns the outcome into one
clear line: under ``Enforce`` a :class:`NetworkError` (the process exits with status 2 instead
of running unsecured), under ``Permissive`` a warning, and the process runs without security.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import MutableMapping, Sequence

RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
STATIC_PEERS = "ROS_STATIC_PEERS"
LOCALHOST_ONLY = "ROS_LOCALHOST_ONLY"
SECURITY_ENABLE = "ROS_SECURITY_ENABLE"
SECURITY_STRATEGY = "ROS_SECURITY_STRATEGY"
SECURITY_KEYSTORE = "ROS_SECURITY_KEYSTORE"
#: The values rcl accepts for ROS_AUTOMATIC_DISCOVERY_RANGE (it takes anything else for
#: LOCALHOST with a warning).
RANGES = ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
DEFAULT_RANGE = "LOCALHOST"


class NetworkError(RuntimeError):
    """The process must not start: invalid discovery settings, or security required
    (``Enforce``) and not available."""


def confine_discovery(env: MutableMapping[str, str] = os.environ) -> str:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` in ``env`` unless the user chose a
    range (static peers or not); returns the range. Raises NetworkError for a value rcl does
    not know (rcl would take it for LOCALHOST)."""
    value = env.get(RANGE, "")
    if not value:
        env[RANGE] = DEFAULT_RANGE
        return DEFAULT_RANGE
    if value not in RANGES:
        raise NetworkError(f"{RANGE}={value!r} is not one of {', '.join(RANGES)}")
    return value


def static_peers(env: MutableMapping[str, str] = os.environ) -> list[str]:
    """The static peers of ``ROS_STATIC_PEERS`` (semicolon-separated)."""
    return [p.strip() for p in env.get(STATIC_PEERS, "").split(";") if p.strip()]


def describe_network(domain_id: int, env: MutableMapping[str, str] = os.environ) -> str:
    """One line for a node's start-up log: the domain id, the discovery range and the static
    peers as rcl applies them (``ROS_LOCALHOST_ONLY=1`` overrides both)."""
    if env.get(LOCALHOST_ONLY) == "1":
        return (f"ROS domain {domain_id}, discovery LOCALHOST (ROS_LOCALHOST_ONLY=1), "
                "no static peers")
    peers = static_peers(env)
    return (f"ROS domain {domain_id}, discovery {env.get(RANGE) or 'SUBNET (Jazzy default)'}, "
            f"static peers {', '.join(peers) if peers else 'none'}")


@dataclass(frozen=True)
class SecurityRequest:
    """What the environment and the arguments ask of DDS security."""
    enforce: bool
    keystore: str | None
    enclave: str

    @property
    def strategy(self) -> str:
        return "Enforce" if self.enforce else "Permissive"


def security_request(env: MutableMapping[str, str] = os.environ,
                     args: Sequence[str] | None = None) -> SecurityRequest | None:
    """The security the process is asked for (rcl's reading of the environment), or None if
    ``ROS_SECURITY_ENABLE`` is not ``true``; the enclave from ``--enclave``/``-e`` among the
    ROS arguments of ``args`` (``/`` by default)."""
    if env.get(SECURITY_ENABLE) != "true":
        return None
    return SecurityRequest(enforce=env.get(SECURITY_STRATEGY) == "Enforce",
                           keystore=env.get(SECURITY_KEYSTORE) or None,
                           enclave=_enclave_argument(args) or "/")


def _enclave_argument(args: Sequence[str] | None) -> str | None:
    in_ros_args, enclave = False, None
    args = list(args or [])
    for i, arg in enumerate(args):
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif in_ros_args and arg in ("--enclave", "-e") and i + 1 < len(args):
            enclave = args[i + 1]
    return enclave


@lru_cache(maxsize=1)
def middleware_security() -> tuple[bool, str]:
    """Whether the middleware accepts DDS security, found by trying: a node in a throwaway
    context, given an empty enclave of a temporary keystore under ``Permissive``. Returns
    (supported, the middleware's reason when not). The environment is restored afterwards."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    names = (SECURITY_ENABLE, SECURITY_STRATEGY, SECURITY_KEYSTORE)
    saved = {name: os.environ.get(name) for name in names}
    with tempfile.TemporaryDirectory(prefix="security-probe-") as keystore:
        (Path(keystore) / "enclaves" / "probe").mkdir(parents=True)
        os.environ.update({SECURITY_ENABLE: "true", SECURITY_STRATEGY: "Permissive",
                           SECURITY_KEYSTORE: keystore})
        context = Context()
        try:
            rclpy.init(context=context, args=["--ros-args", "--enclave", "/probe"])
            Node("security_probe", context=context, enable_rosout=False,
                 start_parameter_services=False).destroy_node()
            return True, ""
        except Exception as exc:        # rclpy raises RCLError with the middleware's message
            reason = str(exc).split(", at ")[0].removeprefix("error creating node: ")
            return False, " ".join(reason.split())
        finally:
            context.try_shutdown()
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value


def check_security(args: Sequence[str] | None = None,
                   env: MutableMapping[str, str] = os.environ) -> str | None:
    """Check the security the process is asked for before ``rclpy.init``; returns a warning
    to log (None when nothing is wrong or nothing is asked). Raises NetworkError under
    ``Enforce`` when security cannot be had (no keystore or enclave, or a middleware without
    DDS security); under ``Permissive`` removes ``ROS_SECURITY_ENABLE`` from ``env`` then, so
    that the process runs without security, as the strategy asks, and says so."""
    request = security_request(env, args)
    if request is None:
        return None
    problem = None
    if request.keystore is None:
        problem = f"{SECURITY_KEYSTORE} is not set"
    elif not (Path(request.keystore) / "enclaves" / request.enclave.lstrip("/")).is_dir():
        problem = f"no enclave {request.enclave} in the keystore {request.keystore}"
    else:
        supported, reason = middleware_security()
        if not supported:
            problem = f"the middleware has no DDS security ({reason})"
    if problem is None:
        return None
    if request.enforce:
        raise NetworkError(f"DDS security is required ({SECURITY_STRATEGY}=Enforce) but "
                           f"{problem}; not starting")
    env.pop(SECURITY_ENABLE, None)
    return (f"DDS security was asked for ({SECURITY_ENABLE}=true) but {problem}; running "
            f"WITHOUT security ({SECURITY_STRATEGY}=Permissive)")


def prepare_network(args: Sequence[str] | None = None,
                    env: MutableMapping[str, str] = os.environ) -> str | None:
    """Everything a process of the package does before ``rclpy.init``: confine discovery
    (:func:`confine_discovery`) and check security (:func:`check_security`); returns the
    security warning to log, if any. Raises NetworkError when it must not start."""
    confine_discovery(env)
    return check_security(args, env)
