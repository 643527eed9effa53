"""Worker processes that do not outlive the process that started them."""

from __future__ import annotations

import os
import threading
import time

__all__ = ["exit_with_parent"]


def exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Exit this (worker) process soon after its parent, ``parent_pid``, dies.

    A pool's parent killed with SIGKILL cannot stop its workers; they are re-parented and would live on,
    holding memory (and, seen in the kill/restart campaign, spinning). A daemon thread notices the new
    parent id within ``poll_s`` and exits. Meant as a `ProcessPoolExecutor` initializer with
    ``initargs=(os.getpid(),)``: the parent's id comes from the parent, so a parent that died while this
    worker was still starting is noticed too.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(0)

    threading.Thread(target=watch, name="couplingdx-exit-with-parent", daemon=True).start()
