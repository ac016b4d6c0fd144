"""Children die with their parent: pool workers and the SITL process, 2 s after the parent's SIGKILL."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

SLOW_TASK = '''
import os, time
from pathlib import Path

def sleep_task(out_dir, seconds, marks):
    (Path(marks) / f"{os.getpid()}.pid").write_text("")
    time.sleep(seconds)
    (Path(out_dir) / "result.txt").write_text("written after the sleep")
    return {"slept_s": seconds}
'''

POOL_PARENT = '''
import sys
from pathlib import Path
from ndp_cli.execution import LocalExecutor, Task
out, marks = Path(sys.argv[1]), sys.argv[2]
tasks = [Task(f"t{i}", "slowtask:sleep_task", {"seconds": 2.5, "marks": marks}, out / f"t{i}") for i in range(2)]
LocalExecutor(workers=2, retries=0).run(tasks)
'''

SITL_PARENT = '''
import sys, time
from ndp_cli.link.ports import free_port_bases
from ndp_cli.sim.scenario import Scenario
from ndp_cli.sim.server import Ports, SitlProcess
vehicle_base, client_base = free_port_bases(2)
server = SitlProcess(Scenario(), lockstep=False, ports=Ports(vehicle_base, client_base)).start()
print(server.process.pid, vehicle_base, flush=True)
time.sleep(600)
'''


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper is dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return state not in ("Z", "X")


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (through /proc/<pid>/task/*/children)."""
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            for c in kids:
                if c not in found:
                    found.add(c)
                    todo.append(c)
    return found


def _env(tmp_path):
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc to list child processes")
def test_pool_workers_die_with_a_killed_parent_and_write_nothing(tmp_path):
    (tmp_path / "slowtask.py").write_text(SLOW_TASK)
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "out"
    parent = subprocess.Popen([sys.executable, "-c", POOL_PARENT, str(out), str(marks)], env=_env(tmp_path))
    try:
        deadline = time.monotonic() + 60
        while len(list(marks.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = {int(p.stem) for p in marks.glob("*.pid")}
        assert len(workers) == 2, "the workers did not start their tasks"
        children = _descendants(parent.pid)
        assert workers <= children
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    time.sleep(2.0)
    orphans = sorted(p for p in children if _alive(p))
    assert orphans == []
    time.sleep(1.0)  # past the end of the tasks' sleep: a surviving worker would rename its result in now
    assert not list(out.glob("t*"))


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc to list child processes")
def test_the_sitl_process_dies_with_a_killed_parent_and_frees_its_ports(tmp_path):
    import socket

    parent = subprocess.Popen([sys.executable, "-c", SITL_PARENT], stdout=subprocess.PIPE, text=True,
                              env=_env(tmp_path))
    try:
        line = parent.stdout.readline().split()
        assert line, "the SITL did not start"
        child, vehicle_base = int(line[0]), int(line[1])
        assert _alive(child)
        children = _descendants(parent.pid)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    time.sleep(2.0)
    assert sorted(p for p in children if _alive(p)) == []
    for i in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", vehicle_base + i))  # the vehicle ports are free again


def test_a_child_whose_parent_is_already_gone_exits_at_once():
    """The parent died before the child armed the signal: the child must not run on."""
    code = textwrap.dedent("""
        import os
        from ndp_cli.execution.lifetime import die_with_parent
        die_with_parent(os.getppid() + 10_000_000)
        print("ran on")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "ran on" not in proc.stdout


def test_this_platform_uses_the_kernel_signal():
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux only; elsewhere the watcher thread is used")
    code = "import os; from ndp_cli.execution.lifetime import die_with_parent; print(die_with_parent(os.getppid()))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "pdeathsig"


def test_a_worker_does_not_write_for_a_job_that_is_gone(tmp_path, monkeypatch):
    """In a pool worker: no rename once the parent process or the job's folder has gone."""
    from ndp_cli.execution import Task, executor

    (tmp_path / "slowtask.py").write_text(SLOW_TASK)
    monkeypatch.syspath_prepend(str(tmp_path))
    marks = tmp_path / "marks"
    marks.mkdir()
    job = tmp_path / "job"
    job.mkdir()
    task = Task("t", "slowtask:sleep_task", {"seconds": 0.0, "marks": str(marks)}, job / "t")
    monkeypatch.setattr(executor, "_job_parent", os.getppid() + 10_000_000)  # a parent that is not ours
    with pytest.raises(executor.TaskAbandoned, match="is gone"):
        executor.run_task(task)
    monkeypatch.setattr(executor, "_job_parent", os.getppid())
    job.rmdir()
    with pytest.raises(executor.TaskAbandoned, match="job folder"):
        executor.run_task(task)
    assert not job.exists()  # not made again for a job that is gone
    job.mkdir()
    assert executor.run_task(task)["value"] == {"slept_s": 0.0}
    assert (job / "t" / "result.txt").is_file()
