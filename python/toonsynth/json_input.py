"""Reading a JSON input file (job, puppet, pins, analysis) so that anything wrong with it is one error
naming the file and what is wrong: unreadable, not UTF-8 (with the line), not JSON (line and column),
a non-finite number (NaN, Infinity, or a literal too large for a float), or a key given twice in one
object (Python's json keeps the last one silently). What the document must contain is checked by the
reader of each format; `expect` helps it name the field.
"""
import json
import math


class _Refused(ValueError):
    pass


def _finite_float(text):
    v = float(text)
    if not math.isfinite(v):
        raise _Refused("number %s is too large for a float" % text)
    return v


def _no_constant(name):
    raise _Refused("%s is not a number JSON allows (write a finite number)" % name)


def _unique_keys(pairs):
    seen = {}
    for key, value in pairs:
        if key in seen:
            raise _Refused("key '%s' appears twice in one object" % key)
        seen[key] = value
    return seen


def read_json(path, error=ValueError, what="JSON file"):
    """The parsed document at path; error(one line naming the file) on any problem reading it."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise error("%s: cannot read %s (%s)" % (path, what, exc.strerror or exc)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise error("%s: %s is not UTF-8 text (byte 0x%02x on line %d)" % (path, what, raw[exc.start], line)) from None
    try:
        return json.loads(text, object_pairs_hook=_unique_keys, parse_float=_finite_float,
                          parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise error("%s: %s is not valid JSON (line %d, column %d: %s)" % (path, what, exc.lineno, exc.colno, exc.msg)) \
            from None
    except _Refused as exc:
        raise error("%s: %s: %s" % (path, what, exc)) from None


def _kind(value):
    if isinstance(value, bool):
        return "true/false"
    return {dict: "an object", list: "a list", str: "a string", int: "an integer", float: "a number",
            type(None): "null"}.get(type(value), type(value).__name__)


def expect(value, kinds, where, error, path):
    """value if it is one of kinds (type or tuple; bool is never taken for int), else error naming the field."""
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
    if not ok:
        wanted = " or ".join(_kind(k()) if k is not type(None) else "null" for k in kinds)
        raise error("%s: '%s' must be %s, got %s" % (path, where, wanted, _kind(value)))
    return value


def expect_point(value, where, error, path):
    """An [x, y] pair of numbers -> (x, y) floats."""
    if not (isinstance(value, list) and len(value) == 2 and
            all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise error("%s: '%s' must be a point [x, y] of two numbers, got %s" % (path, where, json.dumps(value)))
    return float(value[0]), float(value[1])
