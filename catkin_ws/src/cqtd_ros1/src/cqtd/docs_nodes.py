"""docs/nodes.md's parameter tables, generated from the nodes' config models.

Every node parses its private params once into a pydantic config model (``cqtd_ros1.params``);
the model is the one place a default is stated in code, and docs/nodes.md's table for the node is
the one place it is stated in prose. This module keeps the two the same::

    python -m cqtd.docs_nodes --check   # exit 1, naming the node and key of every row that is
                                        # missing, extra, or has another type, default or range
    python -m cqtd.docs_nodes --write   # rewrite the tables from the models

A table sits between ``<!-- params: NODE -->`` and ``<!-- /params -->`` and has the columns
name, type, default, range, meaning. Name, type, default and range come from the model (nested
models flattened to ``a/b`` keys as they are written under the node's private namespace; a
mapping of models, such as the mux's ``inputs``, per key of its default); the meaning is prose,
kept as written (a new key starts with the field's ``description``). Ranges are the field's
bounds only; cross-field rules (a SLOW threshold below its STOP one) are the meaning's to say.

A model defined in a node script (it imports ROS; ``script:``) is built here from the script's
source with only its ROS-free imports, never importing the script.
This module imports no ROS.
"""

import argparse
import ast
import importlib
import re
import sys
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import yaml
from pydantic import BaseModel

#: The repository root (this file is catkin_ws/src/cqtd_ros1/src/cqtd/docs_nodes.py).
REPO_ROOT = Path(__file__).resolve().parents[5]
NODES_MD = REPO_ROOT / "docs" / "nodes.md"
PACKAGES = REPO_ROOT / "catkin_ws" / "src"

COLUMNS = ("name", "type", "default", "range", "meaning")
BLOCK = re.compile(r"(<!-- params: (?P<node>[\w.]+) -->\n)(?P<body>.*?)(<!-- /params -->)",
                   re.DOTALL)


@dataclass(frozen=True)
class NodeParams:
    """Where a node's parameters are defined.

    Attributes:
        node: the node's name (its table's marker).
        model: ``module:Class`` of its config model, or ``script:PATH:Class`` for a model defined
            in a node script (PATH relative to catkin_ws/src).
        config: the YAML file its launch files load (relative to catkin_ws/src;
            ``FILE#section`` for one section of it), "" for none. Its values must be the model's
            defaults, so that the table's default is the one the node runs with.
    """

    node: str
    model: str
    config: str = ""


NODES: Tuple[NodeParams, ...] = (
    NodeParams("team_planner_node", "cqtd.planning.transport:TransportConfig",
               "cqtd_ros1/config/planner.yaml"),
    NodeParams("tracker_node", "cqtd.tracking.controller:TrackerNodeConfig",
               "cqtd_ros1/config/tracker.yaml"),
    NodeParams("pose_ekf_node", "cqtd.estimation.config:PoseEkfNodeConfig",
               "cqtd_ros1/config/ekf.yaml"),
    NodeParams("payload_monitor_node", "cqtd.safety.monitor:PayloadMonitorNodeConfig",
               "cqtd_ros1/config/safety.yaml"),
    NodeParams("cmd_mux_node", "cqtd.command.mux:MuxConfig",
               "cqtd_ros1/config/mux.yaml"),
    NodeParams("team_teleop_node", "cqtd.command.teleop:TeamTeleopConfig",
               "cqtd_ros1/config/teleop.yaml#team_teleop"),
    NodeParams("teleop_keyboard", "cqtd.command.teleop:KeyboardConfig",
               "cqtd_ros1/config/teleop.yaml#teleop_keyboard"),
    NodeParams("trial_logger_node", "cqtd.io.trial_logger:TrialLoggerConfig"),
    NodeParams("champ_bridge_node", "cqtd.command.bridge:BridgeConfig",
               "go1_champ_bridge/config/bridge.yaml"),
    NodeParams("cmd_watchdog_node", "cqtd.command.watchdog:WatchdogConfig",
               "go1_champ_bridge/config/watchdog.yaml"),
    NodeParams("mock_champ_node", "cqtd.sim.go1:MockChampConfig",
               "go1_champ_bridge/config/mock.yaml"),
    NodeParams("sim_payload_node", "cqtd.sim.go1:SimPayloadConfig",
               "go1_champ_bridge/config/sim_payload.yaml"),
)


@dataclass(frozen=True)
class Row:
    """One parameter: the table's cells (``None`` = not known from the code: kept as written)."""

    name: str
    type: Optional[str]
    default: Optional[str]
    range: Optional[str]
    meaning: str = ""


class DocsError(ValueError):
    """docs/nodes.md cannot be read as this module writes it (a block or table is malformed)."""


# ------------------------------------------------------------------ models -> rows
def _script_model(path: str, name: str) -> type:
    """The class ``name`` of a node script, built without importing the script: the script's
    ``from X import Y`` lines of ROS-free modules (cqtd, pydantic, typing) give its names."""
    source = (PACKAGES / path).read_text()
    tree = ast.parse(source, filename=path)
    namespace: Dict[str, Any] = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                node.module.split(".")[0] in ("cqtd", "pydantic", "typing"):
            module = importlib.import_module(node.module)
            for alias in node.names:
                namespace[alias.asname or alias.name] = getattr(module, alias.name)
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name]
    if not classes:
        raise DocsError("%s defines no class %s" % (path, name))
    exec(compile(ast.Module(body=classes, type_ignores=[]), path, "exec"), namespace)
    return namespace[name]


def load_model(spec: str) -> type:
    """The model class a ``NodeParams.model`` names."""
    if spec.startswith("script:"):
        _, path, name = spec.split(":")
        return _script_model(path, name)
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _unwrap_optional(tp: Any) -> Any:
    args = typing.get_args(tp)
    if typing.get_origin(tp) is typing.Union and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0] if len(rest) == 1 else tp
    return tp


def type_name(tp: Any) -> str:
    """A field's type as the tables write it: float, int, bool, str, list[str], dict ..."""
    tp = _unwrap_optional(tp)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "str"
    if origin in (list, List, tuple, Tuple, Sequence):
        args = typing.get_args(tp)
        return "list[%s]" % (type_name(args[0]) if args else "any")
    if origin in (dict, Dict):
        args = typing.get_args(tp)
        if args and args[1] is not Any:
            return "dict[%s, %s]" % (type_name(args[0]), type_name(args[1]))
        return "dict"
    if tp is Any:
        return "any"
    return getattr(tp, "__name__", str(tp))


def format_value(value: Any) -> str:
    """A default as the tables write it (YAML's spelling: true, "", [a, b], {k: v})."""
    if value is None:
        return "absent"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "%g" % value if abs(value) >= 1e5 else repr(value)
    if isinstance(value, str):
        return value if value else '""'
    if isinstance(value, (list, tuple)):
        return "[%s]" % ", ".join(format_value(v) for v in value)
    if isinstance(value, dict):
        return "{%s}" % ", ".join("%s: %s" % (k, format_value(v)) for k, v in value.items())
    return str(value)


def _number(v: Any) -> str:
    return "%g" % v


def range_text(field: Any) -> str:
    """A field's bounds (from its annotated constraints) or its allowed values; '' if none."""
    tp = _unwrap_optional(field.annotation)
    if typing.get_origin(tp) is typing.Literal:
        return ", ".join(str(a) for a in typing.get_args(tp))
    bounds: Dict[str, Any] = {}
    for item in field.metadata:
        for attr in ("gt", "ge", "lt", "le", "min_length", "max_length"):
            if getattr(item, attr, None) is not None:
                bounds[attr] = getattr(item, attr)
    lo = ("(", bounds["gt"]) if "gt" in bounds else ("[", bounds["ge"]) if "ge" in bounds else None
    hi = (")", bounds["lt"]) if "lt" in bounds else ("]", bounds["le"]) if "le" in bounds else None
    parts = []
    if lo and hi:
        parts.append("%s%s, %s%s" % (lo[0], _number(lo[1]), _number(hi[1]), hi[0]))
    elif lo:
        parts.append("%s %s" % (">" if lo[0] == "(" else ">=", _number(lo[1])))
    elif hi:
        parts.append("%s %s" % ("<" if hi[0] == ")" else "<=", _number(hi[1])))
    n_min, n_max = bounds.get("min_length"), bounds.get("max_length")
    if tp is str and n_min == 1 and n_max is None:
        parts.append("non-empty")
    elif n_min is not None and n_min == n_max:
        parts.append("%d items" % n_min)
    elif n_min is not None or n_max is not None:
        parts.append("%s to %s items" % (n_min or 0, "any" if n_max is None else n_max))
    return ", ".join(parts)


def model_rows(model: type, instance: Optional[BaseModel] = None, prefix: str = "") -> List[Row]:
    """Every leaf parameter of ``model`` with the default ``instance`` holds (the model's own
    defaults at the top level; a nested model's defaults are its parent's default instance)."""
    if instance is None:
        instance = model()
    rows: List[Row] = []
    for name, field in model.model_fields.items():
        key = prefix + name
        value = getattr(instance, name)
        tp = _unwrap_optional(field.annotation)
        if _is_model(tp) and value is not None:
            rows += model_rows(tp, value, key + "/")
            continue
        args = typing.get_args(tp)
        if typing.get_origin(tp) in (dict, Dict) and len(args) == 2 and _is_model(args[1]):
            for sub, sub_value in value.items():     # e.g. the mux's inputs: one block per input
                rows += model_rows(args[1], sub_value, "%s/%s/" % (key, sub))
            continue
        rows.append(Row(key, type_name(field.annotation), format_value(value),
                        range_text(field), field.description or ""))
    return rows


def code_rows(params: NodeParams) -> List[Row]:
    """A node's parameters as its code defines them."""
    return model_rows(load_model(params.model))


# ------------------------------------------------------------------ the document
def _cells(line: str) -> List[str]:
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if len(cells) > len(COLUMNS):                     # a '|' inside the meaning
        cells = cells[:len(COLUMNS) - 1] + [" | ".join(cells[len(COLUMNS) - 1:])]
    return cells


def parse_table(body: str, node: str) -> List[Row]:
    """The rows of one block's table (``DocsError`` naming the node when it is malformed)."""
    lines = [ln for ln in body.splitlines() if ln.strip()]
    if len(lines) < 2 or tuple(c.lower() for c in _cells(lines[0])) != COLUMNS:
        raise DocsError("docs/nodes.md, %s: the params table must start with the header | %s |"
                        % (node, " | ".join(COLUMNS)))
    rows = []
    for line in lines[2:]:
        cells = _cells(line)
        if len(cells) != len(COLUMNS):
            raise DocsError("docs/nodes.md, %s: a row without %d cells: %s"
                            % (node, len(COLUMNS), line))
        name = cells[0].strip("`")
        rows.append(Row(name, cells[1], cells[2].strip("`"), cells[3], cells[4]))
    return rows


def render_table(rows: Sequence[Row]) -> str:
    out = ["| %s |" % " | ".join(COLUMNS), "|%s" % ("---|" * len(COLUMNS))]
    for r in rows:
        out.append("| `%s` | %s | %s | %s | %s |" % (r.name, r.type, "`%s`" % r.default,
                                                    r.range, r.meaning))
    return "\n".join(out) + "\n"


def doc_blocks(text: str) -> Dict[str, List[Row]]:
    """Each node's documented rows, by node name."""
    blocks: Dict[str, List[Row]] = {}
    for m in BLOCK.finditer(text):
        if m.group("node") in blocks:
            raise DocsError("docs/nodes.md: two params tables for %s" % m.group("node"))
        blocks[m.group("node")] = parse_table(m.group("body"), m.group("node"))
    return blocks


def compare(node: str, code: Sequence[Row], docs: Sequence[Row]) -> List[str]:
    """One line per difference between a node's code and its table, naming the key."""
    problems = []
    documented = {r.name: r for r in docs}
    known = {r.name for r in code}
    for r in code:
        d = documented.get(r.name)
        if d is None:
            problems.append("%s: parameter `%s` (default %s) is missing from docs/nodes.md"
                            % (node, r.name, r.default))
            continue
        for col in ("type", "default", "range"):
            want = getattr(r, col)
            if want is not None and getattr(d, col) != want:
                problems.append("%s: parameter `%s`: docs/nodes.md says %s %r, the code %r"
                                % (node, r.name, col, getattr(d, col), want))
    for d in docs:
        if d.name not in known:
            problems.append("%s: docs/nodes.md documents `%s`, which is not one of its "
                            "parameters" % (node, d.name))
    return problems


def config_problems(params: NodeParams) -> List[str]:
    """Where the node's shipped YAML is not valid for its model or sets a value other than the
    model's default (one line each, naming the key)."""
    if not params.config:
        return []
    path, _, section = params.config.partition("#")
    data = yaml.safe_load((PACKAGES / path).read_text()) or {}
    if section:
        data = data.get(section) or {}
    model = load_model(params.model)
    try:
        shipped = model.model_validate(data)
    except ValueError as err:
        return ["%s: %s is not valid for its model: %s" % (params.node, params.config,
                                                            str(err).splitlines()[0])]
    defaults = {r.name: r.default for r in model_rows(model)}
    return ["%s: %s sets `%s` to %s, the model's default is %s (the table states one default: "
            "make them agree)" % (params.node, params.config, r.name, r.default,
                                  defaults.get(r.name))
            for r in model_rows(model, shipped) if defaults.get(r.name) != r.default]


def check(text: Optional[str] = None) -> List[str]:
    """Every difference between docs/nodes.md (or ``text``) and the code; [] if none."""
    text = NODES_MD.read_text() if text is None else text
    blocks = doc_blocks(text)
    problems = []
    for params in NODES:
        if params.node not in blocks:
            problems.append("%s: docs/nodes.md has no params table (<!-- params: %s -->)"
                            % (params.node, params.node))
            continue
        problems += compare(params.node, code_rows(params), blocks[params.node])
        problems += config_problems(params)
    for node in sorted(set(blocks) - {p.node for p in NODES}):
        problems.append("%s: docs/nodes.md has a params table for a node this module does not "
                        "know (add it to NODES)" % node)
    return problems


def write(text: str) -> str:
    """``text`` with every known node's table regenerated: the code's rows in the code's order,
    each keeping its documented meaning (a new row: the field's description; a cell the code
    cannot tell, as documented)."""
    by_node = {p.node: p for p in NODES}

    def regenerate(m: "re.Match") -> str:
        node = m.group("node")
        if node not in by_node:
            return m.group(0)
        documented = {r.name: r for r in parse_table(m.group("body"), node)}
        rows = []
        for r in code_rows(by_node[node]):
            d = documented.get(r.name)
            rows.append(Row(r.name,
                            r.type if r.type is not None else (d.type if d else ""),
                            r.default if r.default is not None else (d.default if d else ""),
                            r.range if r.range is not None else (d.range if d else ""),
                            d.meaning if d and d.meaning else r.meaning))
        return m.group(1) + render_table(rows) + m.group(4)

    return BLOCK.sub(regenerate, text)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cqtd.docs_nodes", description=__doc__.split(
        "\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 if a table differs")
    mode.add_argument("--write", action="store_true", help="regenerate the tables in place")
    parser.add_argument("--file", type=Path, default=NODES_MD, help="default docs/nodes.md")
    args = parser.parse_args(argv)
    text = args.file.read_text()
    if args.write:
        args.file.write_text(write(text))
    problems = check(args.file.read_text())
    for line in problems:
        print(line)
    if args.check or problems:
        print("%s: %s" % (args.file, "%d difference(s) from the code" % len(problems)
                          if problems else "every parameter table matches the code"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
