#!/usr/bin/env python3
"""Independent check of a dpoom session recording with the PyPI `mcap` reader.

Usage: check_mcap.py FILE [--expect-topic TOPIC ...] [--dump-poses OUT.json]

Reads every message of FILE through `mcap.reader.make_reader` (which needs a finished file: the
summary and the closing magic), decodes each JSON message and validates it against its channel's
JSON schema: with `jsonschema` when installed, else with a minimal checker of required fields and
types. Also checks that every base64 `data` field decodes to the size its message declares, and
that the `dpoom.session` metadata record is present. With `--dump-poses`, also writes the pose of
every `/dpoom/state` message as `[[stamp_s, x_m, y_m, yaw_rad], ...]` to OUT.json (so a test can
compare what dpoom replays with what an independent reader finds in the file).

Exit status: 0 all good, 1 a message failed, 2 the file cannot be read, 3 `mcap` is not
installed (the caller skips).
"""
import base64
import json
import sys

try:
    from mcap.reader import make_reader
except ImportError as e:  # the Rust test prints this and skips
    print(f"cannot import mcap: {e}", file=sys.stderr)
    sys.exit(3)

try:
    import jsonschema  # type: ignore
except ImportError:
    jsonschema = None

TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def minimal_check(schema, value, at):
    """Required keys, declared types, enums, oneOf, recursively. Returns a list of problems."""
    problems = []
    if "oneOf" in schema:
        if not any(not minimal_check(alt, value, at) for alt in schema["oneOf"]):
            problems.append(f"{at}: {value!r} matches no alternative")
        return problems
    t = schema.get("type")
    if t is not None and not TYPES[t](value):
        return [f"{at}: {value!r} is not {t}"]
    if "enum" in schema and value not in schema["enum"]:
        problems.append(f"{at}: {value!r} not in {schema['enum']}")
    if isinstance(value, dict):
        for k in schema.get("required", []):
            if k not in value:
                problems.append(f"{at}: missing {k}")
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                problems += minimal_check(sub, value[k], f"{at}.{k}")
    if isinstance(value, list) and "items" in schema:
        for i, x in enumerate(value):
            problems += minimal_check(schema["items"], x, f"{at}[{i}]")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            problems.append(f"{at}: {value} < {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            problems.append(f"{at}: {value} > {schema['maximum']}")
    return problems


def check_bytes(schema_name, msg):
    """Sizes of base64 payloads against the fields that describe them."""
    if schema_name == "foxglove.RawImage":
        data = base64.b64decode(msg["data"], validate=True)
        if len(data) != msg["step"] * msg["height"]:
            return [f"RawImage data is {len(data)} bytes, step*height = {msg['step'] * msg['height']}"]
        bpp = {"16UC1": 2, "32FC1": 4}.get(msg["encoding"])
        if bpp is None or msg["step"] != msg["width"] * bpp:
            return [f"RawImage encoding {msg['encoding']} with step {msg['step']} and width {msg['width']}"]
    if schema_name == "foxglove.Grid":
        data = base64.b64decode(msg["data"], validate=True)
        if msg["row_stride"] <= 0 or len(data) % msg["row_stride"] != 0:
            return [f"Grid data of {len(data)} bytes is not whole rows of {msg['row_stride']}"]
        if msg["row_stride"] != msg["column_count"] * msg["cell_stride"]:
            return ["Grid row_stride != column_count * cell_stride"]
    return []


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path = argv[1]
    expected = [argv[i + 1] for i, a in enumerate(argv) if a == "--expect-topic" and i + 1 < len(argv)]
    dump = [argv[i + 1] for i, a in enumerate(argv) if a == "--dump-poses" and i + 1 < len(argv)]
    poses = []
    validators = {}
    counts = {}
    failures = []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            names = [m.name for m in reader.iter_metadata()]
            if "dpoom.session" not in names:
                failures.append(f"no dpoom.session metadata (have {names})")
            for schema, channel, message in reader.iter_messages():
                if schema is None or schema.encoding != "jsonschema" or channel.message_encoding != "json":
                    failures.append(f"{channel.topic}: not a JSON channel with a JSON schema")
                    continue
                if schema.id not in validators:
                    s = json.loads(schema.data)
                    if jsonschema is not None:
                        cls = jsonschema.validators.validator_for(s)
                        cls.check_schema(s)
                        validators[schema.id] = (s, cls(s))
                    else:
                        validators[schema.id] = (s, None)
                s, validator = validators[schema.id]
                msg = json.loads(message.data)
                if validator is not None:
                    problems = [f"{channel.topic}: {e.message}" for e in validator.iter_errors(msg)]
                else:
                    problems = minimal_check(s, msg, channel.topic)
                problems += [f"{channel.topic}: {p}" for p in check_bytes(schema.name, msg)]
                # foxglove.FrameTransforms has no timestamp of its own: each transform has one.
                if schema.name == "foxglove.FrameTransforms":
                    ts = (msg.get("transforms") or [{}])[0].get("timestamp", {})
                else:
                    ts = msg.get("timestamp", {})
                if ts.get("sec", -1) * 1_000_000_000 + ts.get("nsec", 0) != message.log_time:
                    problems.append(f"{channel.topic}: timestamp {ts} != log time {message.log_time}")
                failures += problems[:3]
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == "/dpoom/state" and not problems:
                    p = msg["pose"]
                    stamp = msg.get("stamp_s", message.log_time * 1e-9)
                    poses.append([stamp, p["x_m"], p["y_m"], p["yaw_rad"]])
    except Exception as e:  # noqa: BLE001 - any reader failure means the file is unreadable
        print(f"cannot read {path}: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    if dump:
        with open(dump[0], "w") as f:
            json.dump(poses, f)
    for t in expected:
        if counts.get(t, 0) == 0:
            failures.append(f"no messages on {t}")
    total = sum(counts.values())
    mode = "jsonschema" if jsonschema is not None else "minimal checker"
    for topic in sorted(counts):
        print(f"{topic}: {counts[topic]}")
    if failures:
        for f in failures[:20]:
            print(f"FAIL {f}", file=sys.stderr)
        print(f"{total - len(failures)} passed, {len(failures)} failed ({mode})")
        return 1
    print(f"checked {total} messages on {len(counts)} channels with {mode}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
