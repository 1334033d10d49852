"""Processes as Linux's ``/proc`` shows them: the tree under a process, each one named as the
ROS node it runs, its CPU time, resident memory and whether it still runs.

One reader for the tools that watch a launched graph from outside: the soak (peak memory,
processes left running), ``graph_load`` (CPU per node) and the trial logger's supervisor
(is the recorder still alive). Every function answers for a process that has gone (or never
was) without raising: None, False or an empty result.
"""

import os
from typing import Dict, List, Optional, Sequence

#: Clock ticks per second of the times in ``/proc/<pid>/stat``.
TICK_HZ = os.sysconf("SC_CLK_TCK")

#: Programs known by a word of their command line, with the name they are shown by.
_KNOWN = (("rosbag/record", "rosbag record"), ("rosmaster", "rosmaster"),
          ("roslaunch", "roslaunch"), ("roscore", "roscore"))
#: A Python process started by multiprocessing, named after the process that started it.
_HELPERS = (("multiprocessing.spawn", "worker"),
            ("multiprocessing.resource_tracker", "resource tracker"),
            ("multiprocessing.forkserver", "fork server"))


def _stat(pid: int) -> Optional[List[str]]:
    """The fields of ``/proc/<pid>/stat`` after the command name (state, ppid, ...)."""
    try:
        with open("/proc/%d/stat" % pid) as f:
            stat = f.read()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2:].split()


def parent(pid: int) -> Optional[int]:
    fields = _stat(pid)
    return int(fields[1]) if fields else None


def alive(pid: int) -> bool:
    """Running (a zombie, dead but not yet reaped, is not)."""
    fields = _stat(pid)
    return bool(fields) and fields[0] != "Z"


def cpu_ticks(pid: int) -> Optional[int]:
    """User + system time of ``pid`` in clock ticks (``TICK_HZ`` a second)."""
    fields = _stat(pid)
    return int(fields[11]) + int(fields[12]) if fields else None


def rss_mb(pid: int) -> Optional[float]:
    """Resident memory, MiB."""
    try:
        with open("/proc/%d/status" % pid) as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def descendants(roots: Sequence[int], include_roots: bool = False) -> List[int]:
    """Every live process under ``roots`` (children, their children, ...), sorted; with
    ``include_roots`` the roots that still run too."""
    children = {}   # type: Dict[int, List[int]]
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            ppid = parent(int(entry))
            if ppid is not None:
                children.setdefault(ppid, []).append(int(entry))
    out = [r for r in roots if include_roots and parent(r) is not None]
    todo = list(roots)
    while todo:
        kids = children.get(todo.pop(), [])
        out.extend(kids)
        todo.extend(kids)
    return sorted(set(out))


def cmdline(pid: int) -> List[str]:
    """The words of ``pid``'s command line."""
    try:
        with open("/proc/%d/cmdline" % pid, "rb") as f:
            return [w.decode(errors="replace") for w in f.read().split(b"\0") if w]
    except OSError:
        return []


def environ(pid: int) -> Dict[str, str]:
    """The environment ``pid`` was started with (empty where it may not be read: another
    user's process)."""
    try:
        with open("/proc/%d/environ" % pid, "rb") as f:
            return dict(kv.decode(errors="replace").split("=", 1)
                        for kv in f.read().split(b"\0") if b"=" in kv)
    except OSError:
        return {}


def name_of(words: Sequence[str], env: Dict[str, str], parent_name: str = "") -> str:
    """A readable name for a command line: ``/<ns>/<node>`` from roslaunch's ``__name:=`` and
    ``ROS_NAMESPACE``; the recorder, master and launcher by name; a multiprocessing helper
    as ``<parent_name> (worker)`` (or ``(resource tracker)``); else the program (a Python
    program: its module or script, or the interpreter for ``-c``)."""
    node = next((w.split(":=", 1)[1] for w in words if w.startswith("__name:=")), "")
    if node:
        ns = env.get("ROS_NAMESPACE", "").strip("/")
        return "/" + "/".join(p for p in (ns, node) if p)
    joined = " ".join(words)
    for token, label in _KNOWN:
        if token in joined:
            return label
    for token, label in _HELPERS:
        if token in joined:
            return "%s (%s)" % (parent_name or "?", label)
    if not words:
        return "?"
    program = os.path.basename(words[0])
    if not program.startswith("python"):
        return program
    rest = list(words[1:])
    for i, w in enumerate(rest):
        if w == "-m" and i + 1 < len(rest):
            return rest[i + 1]
        if w == "-c":
            return program
        if not w.startswith("-"):
            return os.path.basename(w)
    return program


def process_name(pid: int) -> str:
    """``name_of`` for a running process ("" when it has gone)."""
    words = cmdline(pid)
    if not words:
        return ""
    ppid = parent(pid)
    up = process_name(ppid) if ppid and any(t in " ".join(words) for t, _ in _HELPERS) else ""
    return name_of(words, environ(pid), up)


def process_names(pids: Sequence[int]) -> Dict[int, str]:
    """``process_name`` of each pid (those that have gone are left out)."""
    names = {pid: process_name(pid) for pid in pids}
    return {pid: n for pid, n in names.items() if n}
