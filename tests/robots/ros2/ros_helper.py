"""Run by the ROS 2 venv's python (rclpy lives there, refcart does not): ``ros_helper.py COMMAND``,
a JSON request on stdin, a JSON answer on stdout.

- ``serialize``: ``[{"type": "geometry_msgs/msg/Twist", "fields": {...}}, ...]`` -> the hex of
  ``rclpy.serialization.serialize_message`` of each message built from its (nested) fields;
- ``hashes``: ``["geometry_msgs/msg/Twist", ...]`` -> ``{type: RIHS01 hash}`` read from the wheels'
  ``share/<pkg>/msg/<Type>.json``, and for ``tf2_msgs/msg/TFMessage`` (no wheel) computed by the ROS
  tool itself (``rosidl_adapter`` + ``rosidl_generator_type_description``) from its definition.
"""

from __future__ import annotations

import importlib
import json
import sys
import tempfile
from pathlib import Path

#: tf2_msgs/msg/TFMessage.msg of ros2/geometry2 (its only field)
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def msg_class(ros_type: str):
    """``geometry_msgs/msg/Twist`` or ``geometry_msgs/Twist`` (rclpy's field type names) -> the class."""
    parts = ros_type.split("/")
    return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[-1])


def build(cls, fields: dict):
    msg = cls()
    types = cls.get_fields_and_field_types()
    for name, value in fields.items():
        t = types[name]
        if isinstance(value, dict):
            setattr(msg, name, build(msg_class(t), value))
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            elem = t[len("sequence<"):-1] if t.startswith("sequence<") else t.split("[")[0]
            setattr(msg, name, [build(msg_class(elem), v) for v in value])
        else:
            setattr(msg, name, value)
    return msg


def serialize(req: list) -> list:
    from rclpy.serialization import serialize_message

    return [serialize_message(build(msg_class(r["type"]), r["fields"])).hex() for r in req]


def tf_message_hash(share: Path) -> str:
    from rosidl_adapter.msg import convert_msg_to_idl
    from rosidl_generator_type_description import generate_type_hash

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "tf2_msgs" / "msg").mkdir(parents=True)
        (d / "tf2_msgs" / "msg" / "TFMessage.msg").write_text(TF_MESSAGE_MSG)
        convert_msg_to_idl(d / "tf2_msgs", "tf2_msgs", Path("msg/TFMessage.msg"), d / "idl" / "msg")
        args = {"package_name": "tf2_msgs", "output_dir": str(d / "out"),
                "idl_tuples": [f"{d / 'idl'}:msg/TFMessage.idl"],
                "include_paths": [f"{p}:{share / p}"
                                  for p in ("geometry_msgs", "std_msgs", "builtin_interfaces")]}
        (d / "args.json").write_text(json.dumps(args))
        out = generate_type_hash(str(d / "args.json"))
        return json.loads(Path(out[0]).read_text())["type_hashes"][0]["hash_string"]


def hashes(req: list) -> dict:
    share = Path(sys.prefix) / "share"
    out = {}
    for ros_type in req:
        pkg, _, name = ros_type.split("/")
        path = share / pkg / "msg" / f"{name}.json"
        if path.exists():
            out[ros_type] = json.loads(path.read_text())["type_hashes"][0]["hash_string"]
        elif ros_type == "tf2_msgs/msg/TFMessage":
            out[ros_type] = tf_message_hash(share)
    return out


def main() -> int:
    req = json.load(sys.stdin)
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # rosidl tools print progress lines
        answer = {"serialize": serialize, "hashes": hashes}[sys.argv[1]](req)
    json.dump(answer, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
