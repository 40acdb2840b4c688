"""One study over many processes and hosts: ``jax.distributed`` under the ``cpjax`` verbs.

A verb that takes these flags runs the same program in every process (SPMD).  The processes form
one global device mesh (``cpjax.sharding.make_mesh("all")`` spans every process's devices once
:func:`initialize` ran); a batch of seeds is split over it, each process runs its slice, and the
results are gathered to every process (:func:`gather`), so every process takes the same decisions
(the chosen Δ, what a resumed run skips).  Only process 0 writes files (:func:`is_writer`;
``cpjax.checkpoint.atomic_write_bytes`` asks it), each write an atomic rename.

    cpjax sweep --processes 2 ...                        # two local processes, a free port on 127.0.0.1
    cpjax sweep --coordinator HOST:PORT --num-processes N --process-id I ...   # one per host

Collectives: gloo on the CPU (set before ``jax.distributed.initialize``), NCCL on GPUs.

Faults.  JAX's distributed runtime ends a process whose peer died with a C++ abort and pages of
log; a process whose peer never joined waits out its timeout the same way.  So the process that
runs the verb is always the child of a small supervisor (:func:`supervise`: the ``--processes``
launcher, or, with ``--coordinator``, one supervisor per process) that hides that log and turns the
way its child ended into one line: a peer that never joined (``--join-timeout``), one that stopped
sending heartbeats (``--peer-timeout``), a lost coordinator.  Exit code 1 for a fault, 2 for bad
input, no traceback.  Every file was written by an atomic rename, so nothing is half-written, and
re-running the same command resumes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

CHILD_ENV = "CPJAX_DISTRIBUTED_CHILD"  # set in the process that runs the verb (under a supervisor)
GRACE_S = 5.0  # once a process failed, how long the supervisor lets the others end on their own
FAULT = 1  # the exit code of a fault (a peer lost, never joined); bad input stays 2

_STATE = {"process_id": 0, "num_processes": 1}


@dataclass(frozen=True)
class DistributedConfig:
    """Run one study over several processes (one global device mesh)."""

    processes: int = field(default=0, metadata={"help": "spawn this many local processes (coordinator on 127.0.0.1, a "
                                                        "free port); 0: one process, unless --coordinator is given"})
    coordinator: str = field(default="", metadata={"help": "HOST:PORT of process 0 (one process per host, as on a "
                                                           "cluster); with --num-processes and --process-id"})
    num_processes: int = field(default=0, metadata={"help": "with --coordinator: how many processes in all"})
    process_id: int = field(default=-1, metadata={"help": "with --coordinator: this process's index, 0..N-1 (0 writes "
                                                          "the results)"})
    join_timeout: float = field(default=300.0, metadata={"help": "seconds to wait for every process to join"})
    peer_timeout: float = field(default=60.0, metadata={"help": "seconds without a heartbeat after which a peer "
                                                                "counts as dead and every process stops"})

    def __post_init__(self):
        for name in ("join_timeout", "peer_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 1 <= v <= 86400):
                raise ValueError(f"--{name.replace('_', '-')} must be a number of seconds in 1..86400, got {v!r}")
        if self.processes < 0:
            raise ValueError(f"--processes must be >= 1 (0: one process), got {self.processes}")
        if self.processes and self.coordinator:
            raise ValueError("--processes (spawn local processes) and --coordinator (one process per host) exclude "
                             "each other; pass one")
        if self.coordinator:
            parse_address(self.coordinator)
            if self.num_processes < 1:
                raise ValueError(f"--coordinator needs --num-processes >= 1, got {self.num_processes}")
            if not 0 <= self.process_id < self.num_processes:
                raise ValueError(f"--process-id must be in 0..{self.num_processes - 1} (--num-processes "
                                 f"{self.num_processes}), got {self.process_id}")
        elif self.num_processes or self.process_id != -1:
            raise ValueError("--num-processes and --process-id go with --coordinator HOST:PORT")

    @property
    def active(self) -> bool:
        return bool(self.processes or self.coordinator)


def parse_address(addr: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> ``(host, port)``.

    Raises:
      ValueError: not ``HOST:PORT`` with a port in 1..65535.
    """
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--coordinator must be HOST:PORT with a port in 1..65535, got {addr!r}")
    return host, int(port)


_FLAGS = {"--" + f.name.replace("_", "-"): f for f in dataclasses.fields(DistributedConfig)}


def split_argv(argv: Sequence[str]) -> tuple[DistributedConfig, list[str]]:
    """The distributed flags of a verb's command line, and the rest (the verb's own flags).

    Raises:
      ValueError: a flag without a value, or a value of the wrong type, naming the flag.
    """
    values, rest, argv = {}, [], list(argv)
    i = 0
    while i < len(argv):
        flag, eq, value = argv[i].partition("=")
        if flag not in _FLAGS:
            rest.append(argv[i])
            i += 1
            continue
        if not eq:
            if i + 1 >= len(argv):
                raise ValueError(f"{flag} needs a value")
            value, i = argv[i + 1], i + 1
        f = _FLAGS[flag]
        tp = {"int": int, "float": float, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
        try:
            values[f.name] = tp(value)
        except ValueError:
            raise ValueError(f"{flag} expects {'an integer' if tp is int else 'a number'}, got {value!r}") from None
        i += 1
    return DistributedConfig(**values), rest


def help_text() -> str:
    """The distributed flags, for a verb's ``--help``."""
    lines = ["", "distributed (one study over several processes; docs/distributed.md):"]
    for flag, f in _FLAGS.items():
        lines.append(f"  {flag:<17} {f.metadata['help']} (default: {f.default!r})")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ inside a process
def process_index() -> int:
    """This process's index in the distributed run (0 outside one); starts nothing."""
    return _STATE["process_id"]


def process_count() -> int:
    """How many processes run the study (1 outside a distributed run); starts nothing."""
    return _STATE["num_processes"]


def is_writer() -> bool:
    """Whether this process writes files: process 0 (or the only process)."""
    return _STATE["process_id"] == 0


def initialize(cfg: DistributedConfig) -> None:
    """Join the distributed run (gloo CPU collectives; NCCL on GPUs), before any JAX computation.

    Waits at most ``cfg.join_timeout`` s for every process; then one line on stderr and exit code
    :data:`FAULT` (naming the coordinator and who is missing is left to the supervisor's log).
    """
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    _STATE.update(process_id=cfg.process_id, num_processes=cfg.num_processes)
    done = threading.Event()

    def deadline() -> None:
        if not done.wait(cfg.join_timeout):
            fault(f"not every one of the {cfg.num_processes} processes joined the coordinator at {cfg.coordinator} "
                  f"within {cfg.join_timeout:g} s (--join-timeout); start them all with the same --coordinator and "
                  f"--num-processes, and check that process 0's host and port are reachable")

    threading.Thread(target=deadline, name="cpjax-join-deadline", daemon=True).start()
    jax.distributed.initialize(
        coordinator_address=cfg.coordinator, num_processes=cfg.num_processes, process_id=cfg.process_id,
        initialization_timeout=int(cfg.join_timeout) + 30,  # ours ends it first, with one line
        heartbeat_timeout_seconds=max(int(cfg.peer_timeout), 2),
    )
    done.set()


def fault(message: str) -> None:
    """One line on stderr (``error: process I of N: ...``) and exit code :data:`FAULT` at once.

    ``os._exit``: the interpreter's teardown would wait at JAX's shutdown barrier for peers that
    are gone.  Every file written so far was an atomic rename, so nothing is half-written.
    """
    who = f"process {_STATE['process_id']} of {_STATE['num_processes']}: " if _STATE["num_processes"] > 1 else ""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os.write(2, f"error: {who}{message}\n".encode())
    os._exit(FAULT)


_COLLECTIVE = re.compile(r"gloo|nccl|coordination ?service|collective", re.I)


def is_collective_failure(e: BaseException) -> bool:
    """Whether an exception is a failed collective (a peer that left: gloo / NCCL), not a study's error."""
    return bool(_COLLECTIVE.search(f"{type(e).__name__} {e}"))


def peer_left(e: BaseException) -> None:
    """:func:`fault` for a collective that failed because a peer left mid-run."""
    detail = " ".join(str(e).split())
    m = re.search(r"(Connection closed by peer[^\]]*\]?[:\d]*|Connection reset[^;]*|Timed out[^;]*)", detail, re.I)
    fault(f"a peer process left mid-run ({m.group(1) if m else detail[:160]}); the others stop too. Finished "
          "results are saved; re-run the same command to resume")


def gather(tree: Any) -> Any:
    """``tree`` with every array that spans several processes replaced by its whole value on every
    process (an all-gather; NumPy arrays); other leaves as they are.  A collective: every process
    must call it at the same point."""
    import jax
    import numpy as np

    leaves = jax.tree.leaves(tree)
    if not any(isinstance(x, jax.Array) and not x.is_fully_addressable for x in leaves):
        return tree
    from jax.experimental import multihost_utils

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            if x.is_fully_replicated:
                return np.asarray(x.addressable_data(0))
            return multihost_utils.process_allgather(x, tiled=True)
        return x

    return jax.tree.map(one, tree)


# ------------------------------------------------------------------------------ the supervisor
# what JAX's runtime writes when it gives up: glog lines ("F1222 07:24:01.735270 9629 client.h:80] ..."),
# their continuation and stack-trace lines, gloo's connection notes
_LOG_LINE = re.compile(r"^[IWEF]\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ [\w.\-/]+:\d+\]")
_NOISE = re.compile(r"^(\[Gloo\] |\*\*\* Check failure|    @ +0x|terminate called|  what\(\):)")


def _reason(log: str, cfg: DistributedConfig, pid: int, n: int) -> str:
    """One line for how a process of the run ended abnormally, from the runtime's log."""
    flat = " ".join(log.split())
    m = re.search(r"Task (\d+) heartbeat timeout", flat) or re.search(
        r"stopped sending heartbeats\)?:? ?(\d+)", flat)
    if m:
        return (f"process {m.group(1)} of {n} sent no heartbeat for {cfg.peer_timeout:g} s (--peer-timeout): it "
                "died, hangs or lost the network; the others stop too. Finished results are saved; re-run the "
                "same command to resume")
    if "RegisterTask" in flat or ("DEADLINE_EXCEEDED" in flat and "onnect" in flat):
        return (f"not every one of the {n} processes joined the coordinator at {cfg.coordinator} within "
                f"{cfg.join_timeout:g} s (--join-timeout)")
    if "Polled an error from coordination service" in flat or "UNAVAILABLE" in flat:
        return (f"lost the coordinator (process 0 at {cfg.coordinator}): it ended or cannot be reached; the others "
                "stop too. Finished results are saved; re-run the same command to resume")
    return "the distributed runtime failed (CPJAX_DEBUG=1 shows its log)"


class _Child:
    """One supervised process: its stderr filtered (passed on or held), its runtime log kept."""

    def __init__(self, argv: list[str], env: dict, pid: int, show: bool, quiet_stdout: bool):
        self.pid, self.show = pid, show
        self.log: list[str] = []
        self.errors: list[str] = []  # its "error: ..." lines, held for the supervisor to choose from
        self.dying = False  # a runtime error line was seen: what follows is its log
        self.stopped = False  # ended by the supervisor (after another's fault): never the cause
        self.proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL if quiet_stdout else subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        self.readers = [threading.Thread(target=self._read, args=(self.proc.stderr, True), daemon=True)]
        if not quiet_stdout:  # its table; gloo's connection notes left out
            self.readers.append(threading.Thread(target=self._read, args=(self.proc.stdout, False), daemon=True))
        for r in self.readers:
            r.start()

    def _read(self, pipe, is_err: bool) -> None:
        debug = bool(os.environ.get("CPJAX_DEBUG"))
        buf = b""
        fd = pipe.fileno()
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            buf += chunk
            while True:  # segments ending in \n (lines) or \r (progress bars)
                cut = min((i for i in (buf.find(b"\n"), buf.find(b"\r")) if i >= 0), default=-1)
                if cut < 0:
                    break
                seg, buf = buf[:cut + 1], buf[cut + 1:]
                self._segment(seg.decode("utf-8", "replace"), is_err, debug)
        if buf:
            self._segment(buf.decode("utf-8", "replace"), is_err, debug)

    def _segment(self, seg: str, is_err: bool, debug: bool) -> None:
        to = sys.stderr if is_err else sys.stdout
        line = seg.rstrip("\r\n")
        if _LOG_LINE.match(line):
            self.dying = self.dying or line[0] in "EF"
            self.log.append(line)
        elif _NOISE.match(line) or (self.dying and not line.startswith("error:")):
            self.log.append(line)
        elif line.startswith("error:") and is_err:
            self.errors.append(line)
            return
        elif self.show:
            to.write(seg)
            to.flush()
            return
        if debug:
            sys.stderr.write(seg)

    def ended(self) -> int | None:
        return self.proc.poll()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _how(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"ended with exit code {code}"


def supervise(verb: str, rest: list[str], cfg: DistributedConfig) -> int:
    """Run the verb in child processes and wait for them; returns the exit code.

    ``--processes N``: N children on this host (process 0 passes its progress on, the others are
    quiet); ``--coordinator``: one child, this process's.  When a child fails, the others get
    :data:`GRACE_S` to stop on their own (a survivor's collective fails at once, or the runtime ends
    it), then are ended.  Prints one line
    for a failed run: the child's own error (a cause, not the consequence ``a peer left`` in the
    others), or how a child ended and why (:func:`_reason`).
    """
    if cfg.processes:
        n, coordinator = cfg.processes, f"127.0.0.1:{free_port()}"
        ids = list(range(n))
    else:
        n, coordinator, ids = cfg.num_processes, cfg.coordinator, [cfg.process_id]
    cfg = dataclasses.replace(cfg, processes=0, coordinator=coordinator, num_processes=n, process_id=ids[0])
    children = []
    for i in ids:
        argv = [sys.executable, "-m", "cpjax", verb, *rest, "--coordinator", coordinator, "--num-processes", str(n),
                "--process-id", str(i), "--join-timeout", repr(cfg.join_timeout), "--peer-timeout",
                repr(cfg.peer_timeout)]
        env = {**os.environ, CHILD_ENV: "1"}
        if i:
            env["TQDM_DISABLE"] = "1"  # one progress bar: process 0's
        children.append(_Child(argv, env, i, show=i == 0, quiet_stdout=i != 0))

    def forward(signum, _frame):
        for c in children:
            if c.ended() is None:
                c.proc.send_signal(signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        failed_at = None
        while any(c.ended() is None for c in children):
            time.sleep(0.05)
            if failed_at is None and any(c.ended() not in (None, 0) for c in children):
                failed_at = time.time()
            if failed_at is not None and time.time() - failed_at > GRACE_S:
                for c in children:  # the others did not stop on their own (a hung one never does)
                    if c.ended() is None:
                        c.stopped = True
                        c.proc.kill()
        for c in children:
            for r in c.readers:
                r.join(timeout=5)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    codes = [c.ended() for c in children]
    if all(code == 0 for code in codes):
        return 0
    line, code = _verdict(children, cfg, n)
    print(line, file=sys.stderr, flush=True)
    return code


def _verdict(children: list[_Child], cfg: DistributedConfig, n: int) -> tuple[str, int]:
    """The one line and exit code of a failed run: the cause among its children's ends."""
    consequence = re.compile(r"a peer process left mid-run|sent no heartbeat|lost the coordinator")
    failed = [c for c in children if c.ended() != 0 and not c.stopped] or [c for c in children if c.ended() != 0]
    for c in failed:  # a child's own error that is not a consequence of another's fault
        for e in c.errors:
            if not consequence.search(e):
                return e, c.ended() if c.ended() in (1, 2, 130) else FAULT
    for c in failed:  # killed from outside (not by the runtime's abort): the cause
        if c.ended() < 0 and c.ended() != -signal.SIGABRT and not c.errors:
            tail = ("; the others stop too. Finished results are saved; re-run the same command to resume"
                    if n > 1 else "")
            return f"error: process {c.pid} of {n} {_how(c.ended())}{tail}", FAULT
    for c in failed:
        if c.errors:
            return c.errors[0], c.ended() if c.ended() in (1, 2, 130) else FAULT
    c = failed[0]
    return f"error: process {c.pid} of {n}: {_reason(chr(10).join(c.log), cfg, c.pid, n)}", FAULT
