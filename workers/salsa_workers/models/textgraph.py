"""A minimal reader and writer of TensorFlow's GraphDef text format (the `.pbtxt` that
`cv2.dnn.writeTextGraph` emits), enough to restructure a graph node by node.

A message is a list of ``(field, value)`` pairs; a value is the raw scalar token (a quoted
string stays quoted) or a nested message.
"""

from __future__ import annotations

import re
from typing import Any

_TOKEN = re.compile(r'\s*(?:(\{)|(\})|(:)|("(?:[^"\\]|\\.)*")|([^\s{}:"]+))')


def parse(text: str) -> list:
    tokens = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            if text[pos:].strip() == "":
                break
            raise ValueError(f"text graph: cannot read at character {pos}: {text[pos:pos + 40]!r}")
        tokens.append(next(g for g in m.groups() if g is not None))
        pos = m.end()
    stack: list[list] = [[]]
    i = 0
    while i < len(tokens):
        name = tokens[i]
        if name == "}":
            done = stack.pop()
            stack[-1][-1] = (stack[-1][-1][0], done)
            i += 1
            continue
        if i + 1 < len(tokens) and tokens[i + 1] == "{":
            stack[-1].append((name, None))
            stack.append([])
            i += 2
        elif i + 2 < len(tokens) and tokens[i + 1] == ":":
            if tokens[i + 2] == "{":
                stack[-1].append((name, None))
                stack.append([])
                i += 3
            else:
                stack[-1].append((name, tokens[i + 2]))
                i += 3
        else:
            raise ValueError(f"text graph: unexpected token {name!r}")
    if len(stack) != 1:
        raise ValueError("text graph: unbalanced braces")
    return stack[0]


def dump(msg: list, indent: int = 0) -> str:
    out = []
    pad = "  " * indent
    for name, value in msg:
        if isinstance(value, list):
            out.append(f"{pad}{name} {{\n{dump(value, indent + 1)}{pad}}}\n")
        else:
            out.append(f"{pad}{name}: {value}\n")
    return "".join(out)


def get(msg: list, field: str, default=None):
    for k, v in msg:
        if k == field:
            return v
    return default


def get_all(msg: list, field: str) -> list:
    return [v for k, v in msg if k == field]


def unquote(s: str) -> str:
    return s[1:-1] if s.startswith('"') else s


def quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


# Builders of the attr values the SSD tail needs.
def node(name: str, op: str, inputs=(), attrs: dict | None = None) -> list:
    n: list[tuple[str, Any]] = [("name", quote(name)), ("op", quote(op))]
    n += [("input", quote(i)) for i in inputs]
    for k, v in (attrs or {}).items():
        n.append(("attr", [("key", quote(k)), ("value", v)]))
    return n


def attr_bool(b: bool) -> list:
    return [("b", "true" if b else "false")]


def attr_int(i: int) -> list:
    return [("i", str(int(i)))]


def attr_float(f: float) -> list:
    return [("f", repr(float(f)))]


def attr_str(s: str) -> list:
    return [("s", quote(s))]


def attr_tensor(values, dtype: str) -> list:
    key = {"DT_FLOAT": "float_val", "DT_INT32": "int_val"}[dtype]
    t = [("dtype", dtype), ("tensor_shape", [("dim", [("size", str(len(values)))])])]
    t += [(key, repr(float(v)) if dtype == "DT_FLOAT" else str(int(v))) for v in values]
    return [("tensor", t)]
