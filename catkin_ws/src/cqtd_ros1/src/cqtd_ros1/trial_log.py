"""A trial's files on disk, and the recorder that cannot outlive the trial logger.

A trial ``<id>`` in the log folder is:

* ``<id>.json``: the metadata (revision, calibration, every parameter) and its ``splits``: one
  entry per recording, with the bag, when it started and ended and why, and the ``gaps``
  between recordings (a logger that died and was respawned, a recorder that exited);
* ``<id>.bag``: the first split; ``<id>.split<k>.bag`` the k-th (k >= 2).

The recorder (``rosbag record``'s own ``record`` program) runs under a supervisor
(``python -m cqtd_ros1.trial_log --watch-fd N -- record ...``), in a session of its own. The
supervisor holds the read end of a pipe whose only write end is the logger's: however the logger
dies (SIGKILL included), the kernel closes that end, the supervisor reads EOF and stops the
recorder with SIGINT, so the recorder writes its index and closes the bag. Should the
supervisor itself be killed, the recorder gets SIGINT as its parent-death signal (Linux
``PR_SET_PDEATHSIG``, set in the supervisor, which has no threads). A bag left ``.active``
(the recorder itself killed, power lost) is reindexed by the next logger of the trial (or by
``recover_split``) and renamed to ``.bag``: at most its last, unwritten chunk is lost.
"""

import argparse
import ctypes
import datetime
import json
import os
import select
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional, Sequence

from cqtd.io.trial_logger import DEFAULT_CHUNK_KB
from cqtd_ros1 import procfs

#: s, how long the recorder gets to close its bag after SIGINT before it is killed.
RECORDER_STOP_TIMEOUT_S = 10.0
_PR_SET_PDEATHSIG = 1


def utc_now() -> str:
    return datetime.datetime.utcnow().strftime("%Y%m%dT%H%M%S.%fZ")


def meta_path(log_dir: str, trial_id: str) -> str:
    return os.path.join(log_dir, trial_id + ".json")


def split_bag(log_dir: str, trial_id: str, index: int) -> str:
    """The bag of split ``index`` (1-based): ``<id>.bag``, then ``<id>.split<k>.bag``."""
    name = trial_id + (".bag" if index == 1 else ".split%d.bag" % index)
    return os.path.join(log_dir, name)


def read_meta(path: str) -> Optional[dict]:
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def write_meta(path: str, meta: dict) -> None:
    """Atomically (write, fsync, rename): a crash leaves the old file or the new one."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(meta, f, indent=1, default=str)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def trial_bags(meta: dict) -> List[str]:
    """The trial's bags that exist, in recording order."""
    return [s["bag"] for s in meta.get("splits", []) if os.path.exists(s["bag"])]


def bag_span(path: str) -> Optional[List[float]]:
    """[first, last] message time of a closed bag (s), None if it holds no message."""
    import rosbag

    with rosbag.Bag(path) as bag:
        if bag.get_message_count() == 0:
            return None
        return [bag.get_start_time(), bag.get_end_time()]


def reindex(active: str, bag: str) -> None:
    """Rebuild the index of a bag its recorder left open (``<bag>.active``), then give it its
    final name. Messages in the recorder's unwritten chunk are lost; the rest reads back."""
    import rosbag

    with rosbag.Bag(active, "a", allow_unindexed=True) as b:
        for _ in b.reindex():
            pass
    os.replace(active, bag)


def recover_split(split: dict, cause: str) -> dict:
    """Close the books on a split whose logger did not end it: reindex its bag if it was left
    active, and record when its last message was and why it ended. Returns the split."""
    bag = split["bag"]
    active = bag + ".active"
    notes = []
    if os.path.exists(active) and not os.path.exists(bag):
        try:
            reindex(active, bag)
            notes.append("the bag was left active and was reindexed")
        except Exception as err:  # a bag too broken to reindex stays for a person to look at
            notes.append("the bag was left active and could not be reindexed: %s" % err)
    span = None
    if os.path.exists(bag):
        try:
            span = bag_span(bag)
        except Exception as err:
            notes.append("the bag does not read back: %s" % err)
    else:
        notes.append("no bag on disk")
    split["ended_utc"] = None
    split["last_message_s"] = span[1] if span else None
    split["first_message_s"] = span[0] if span else None
    split["ended_by"] = cause + ("; " + "; ".join(notes) if notes else "")
    return split


def begin_split(meta: dict, log_dir: str, cause: str, now_s: float) -> dict:
    """Add the next split to ``meta`` (a trial already recording: close the last one first, with
    the gap between its last message and ``now_s``). Returns the new split."""
    splits = meta.setdefault("splits", [])
    gaps = meta.setdefault("gaps", [])
    if splits:
        last = splits[-1]
        if "ended_by" not in last:
            recover_split(last, cause)
        start = last.get("last_message_s") or last.get("started_s")
        gaps.append({"after_split": last["index"], "from_s": start, "to_s": now_s,
                     "duration_s": None if start is None else max(0.0, now_s - start),
                     "cause": cause})
    index = len(splits) + 1
    split = {"index": index, "bag": split_bag(log_dir, meta["trial_id"], index),
             "started_utc": utc_now(), "started_s": now_s, "cause": cause}
    splits.append(split)
    return split


# ----------------------------------------------------------------- the recorder


def record_command(bag: str, topics: Sequence[str], chunk_kb: int = DEFAULT_CHUNK_KB
                   ) -> List[str]:
    """rosbag's own ``record`` program (what ``rosbag record`` runs), lz4-compressed, in
    chunks of ``chunk_kb`` KiB (rosbag's default is 768)."""
    import roslib.packages

    found = roslib.packages.find_node("rosbag", "record")
    if not found:
        raise RuntimeError("rosbag's record program is not installed (package rosbag)")
    return [found[0], "--lz4", "--chunksize", str(int(chunk_kb)), "-O", bag] + list(topics)


class Recorder:
    """One split's recorder under its supervisor; the caller keeps the pipe's write end."""

    def __init__(self, cmd: Sequence[str], log_path: str) -> None:
        read_fd, self._write_fd = os.pipe()
        self.log = open(log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "cqtd_ros1.trial_log", "--watch-fd", str(read_fd),
                 "--"] + list(cmd), pass_fds=(read_fd,), stdout=self.log,
                stderr=subprocess.STDOUT, start_new_session=True)
        finally:
            os.close(read_fd)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def returncode(self) -> Optional[int]:
        return self.proc.poll()

    def stop(self, timeout: float = RECORDER_STOP_TIMEOUT_S + 2.0) -> Optional[int]:
        """Close the pipe (the supervisor SIGINTs the recorder) and wait; SIGKILL the session
        after ``timeout``."""
        if self._write_fd is not None:
            os.close(self._write_fd)
            self._write_fd = None
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.log.close()
        return self.proc.returncode


def _set_parent_death_signal(sig: int, parent: int) -> None:
    """In the child, before exec: ``sig`` when the parent dies (and now, if it already has)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(RECORDER_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def supervise(watch_fd: int, cmd: Sequence[str]) -> int:
    """Run ``cmd`` until it exits or ``watch_fd`` reaches EOF (its writer died or closed it),
    or this process gets SIGINT/SIGTERM; then stop it with SIGINT. Returns its exit code."""
    me = os.getpid()
    proc = subprocess.Popen(list(cmd), preexec_fn=lambda: _set_parent_death_signal(
        signal.SIGINT, me))
    stopping: Dict[str, bool] = {"now": False}

    def on_signal(_sig, _frame) -> None:
        stopping["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    while not stopping["now"] and proc.poll() is None:
        try:
            ready, _, _ = select.select([watch_fd], [], [], 0.2)
        except InterruptedError:
            continue
        if ready and not os.read(watch_fd, 4096):
            break                       # EOF: the logger is gone
    return _stop(proc)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description="Supervise a trial's recorder (see module doc).")
    p.add_argument("--watch-fd", type=int, required=True)
    p.add_argument("cmd", nargs=argparse.REMAINDER)
    args = p.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        p.error("no command to supervise")
    return supervise(args.watch_fd, cmd)


def processes_with(arg: str) -> List[int]:
    """The pids whose command line has ``arg`` as one of its words (a trial's recorder and its
    supervisor both name the bag)."""
    return [int(pid) for pid in os.listdir("/proc")
            if pid.isdigit() and procfs.alive(int(pid)) and arg in procfs.cmdline(int(pid))]


def wait_gone(pids: Sequence[int], timeout: float) -> List[int]:
    """The pids still alive after waiting up to ``timeout`` s (for tests and tools)."""
    deadline = time.time() + timeout
    alive = list(pids)
    while alive and time.time() < deadline:
        alive = [p for p in alive if procfs.alive(p)]
        if alive:
            time.sleep(0.05)
    return alive


if __name__ == "__main__":
    sys.exit(main())
