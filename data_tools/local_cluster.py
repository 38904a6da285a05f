"""A real Dask cluster on this machine: a `dask scheduler` and `dask worker` processes.

Not LocalCluster (which runs in the client's process tree and hides what a cluster does):
separate processes that can be killed one by one, as a node of a cluster can die. Used by
``tests/test_batch_distributed.py`` and ``benchmarks/bench_batch.py``; listens on 127.0.0.1.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


class Cluster:
    """A `dask scheduler` and ``n_workers`` single-threaded `dask worker` processes, each in its
    own process group, on 127.0.0.1; :meth:`stop` ends every one of them."""

    def __init__(self, folder: Path, n_workers: int):
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.procs: list[subprocess.Popen] = []
        # The workers run the venv's Python, import colonmatch from this checkout, start in a
        # folder that is not the client's, and use one BLAS thread as LocalCluster's do.
        self.env = {**os.environ, "PYTHONPATH": os.pathsep.join(
                        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
                    "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        scheduler_file = folder / "scheduler.json"
        self._start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(scheduler_file))
        self.address = self._address(scheduler_file)
        self.workers = [self._start("worker", self.address, "--nthreads", "1", "--nworkers", "1",
                                    "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                                    "--name", f"w{i}", "--local-directory", str(folder / f"w{i}"))
                        for i in range(n_workers)]
        self.wait_for_workers(n_workers)

    def _start(self, *args: str) -> subprocess.Popen:
        name = args[0] if args[0] == "scheduler" else f"worker{len(self.procs)}"
        log = open(self.folder / f"{name}.log", "wb")
        cwd = self.folder / "cwd"
        cwd.mkdir(exist_ok=True)
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=cwd, env=self.env,
                             stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        self.procs.append(p)
        return p

    def _address(self, scheduler_file: Path, timeout_s: float = 60) -> str:
        import json

        t = time.monotonic()
        while time.monotonic() - t < timeout_s:
            if self.procs[0].poll() is not None:
                raise RuntimeError(f"dask scheduler exited:\n{self.logs()}")
            try:
                return json.loads(scheduler_file.read_text(encoding="utf-8"))["address"]
            except (FileNotFoundError, ValueError, KeyError):
                time.sleep(0.2)
        raise TimeoutError(f"no scheduler address in {timeout_s} s:\n{self.logs()}")

    def wait_for_workers(self, n: int, timeout_s: float = 120) -> None:
        from dask.distributed import Client

        with Client(self.address, timeout=30) as client:
            client.wait_for_workers(n, timeout=timeout_s)

    def n_workers(self) -> int:
        from dask.distributed import Client

        with Client(self.address, timeout=30) as client:
            return len(client.scheduler_info(n_workers=-1)["workers"])

    def logs(self) -> str:
        return "\n".join(f"--- {f.name}\n{f.read_text(errors='replace', encoding='utf-8')[-3000:]}"
                         for f in sorted(self.folder.glob("*.log")))

    def kill(self, proc: subprocess.Popen) -> None:
        """SIGKILL to ``proc``'s whole group: its node gone, no chance to clean up."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=15)
