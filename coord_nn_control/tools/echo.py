"""``ros2 topic echo`` for machines without ros2cli: print a topic's messages as YAML.

    python -m coord_nn_control.tools.echo TOPIC [--once] [--count N]

The message type is looked up in the graph; the output has the layout of ``ros2 topic echo``
(rosidl_runtime_py's ``message_to_yaml``: one ``field: value`` per line, nested messages
indented, sequences as ``- item`` lists, ``---`` between messages).
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time

import rclpy
from rclpy.node import Node

from msg_config.network import NetworkError, prepare_network
from msg_config.topics import STATE_QOS


def _scalar(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value) if isinstance(value, float) else str(value)


def message_to_yaml(msg, indent: int = 0) -> str:
    """The YAML text ``ros2 topic echo`` prints for ``msg``."""
    pad = "  " * indent
    lines = []
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{pad}{field}:")
            lines.append(message_to_yaml(value, indent + 1).rstrip("\n"))
        elif isinstance(value, (list, tuple)) or hasattr(value, "tolist") or (
                hasattr(value, "typecode")):                   # sequences and arrays
            items = list(value)
            if not items:
                lines.append(f"{pad}{field}: []")
                continue
            lines.append(f"{pad}{field}:")
            for item in items:
                if hasattr(item, "get_fields_and_field_types"):
                    body = message_to_yaml(item, indent + 1).rstrip("\n").split("\n")
                    lines.append(f"{pad}- {body[0].strip()}")
                    lines.extend(body[1:])
                else:
                    lines.append(f"{pad}- {_scalar(item)}")
        else:
            lines.append(f"{pad}{field}: {_scalar(value)}")
    return "\n".join(line for line in lines if line) + "\n"


def _message_class(type_name: str):
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("topic")
    ap.add_argument("--once", action="store_true", help="print one message and exit")
    ap.add_argument("--count", type=int, default=0, help="exit after this many messages")
    ap.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the topic")
    args, ros_args = ap.parse_known_args(argv)
    try:
        warning = prepare_network(ros_args)
    except NetworkError as exc:
        print(f"echo: {exc}", file=sys.stderr)
        return 2
    if warning:
        print(f"echo: {warning}", file=sys.stderr)
    rclpy.init(args=ros_args)
    node = Node("echo")
    topic = node.resolve_topic_name(args.topic)
    deadline, types = time.monotonic() + args.wait, None
    while not types and time.monotonic() < deadline:
        types = dict(node.get_topic_names_and_types()).get(topic)
        rclpy.spin_once(node, timeout_sec=0.1)
    if not types:
        print(f"echo: no publisher of {topic} found", file=sys.stderr)
        return 1
    limit = 1 if args.once else args.count
    seen = 0

    def show(msg) -> None:
        nonlocal seen
        print(message_to_yaml(msg) + "---", flush=True)
        seen += 1

    node.create_subscription(_message_class(types[0]), topic, show, STATE_QOS)
    try:
        while rclpy.ok() and (not limit or seen < limit):
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
