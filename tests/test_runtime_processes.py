"""Worker processes that die with their parent, and signals deferred across a commit (processes.py)."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from ssprisk.runtime.processes import deferred_signals


def test_a_worker_whose_parent_is_already_gone_exits_at_once():
    code = "from ssprisk.runtime.processes import die_with_parent; die_with_parent(-1); print('survived')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == -signal.SIGKILL and "survived" not in res.stdout


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork and /proc")
def test_the_watch_thread_ends_a_worker_whose_parent_dies_without_the_kernel_signal(tmp_path):
    # the middle process forks a worker without asking the kernel for PR_SET_PDEATHSIG (as on
    # other systems), then exits: only the worker's watch thread can end it
    script = textwrap.dedent(
        f"""
        import os, time
        import ssprisk.runtime.processes as p
        p._kernel_death_signal = lambda: False
        pid = os.fork()
        if pid == 0:
            p.die_with_parent(os.getppid())
            open({str(tmp_path / "pid")!r}, "w").write(str(os.getpid()))
            time.sleep(60)
            os.kill(os.getpid(), 9)
        time.sleep(1.0)
        """
    )
    subprocess.run([sys.executable, "-c", script], timeout=60, check=True)
    worker = int((tmp_path / "pid").read_text())
    for _ in range(50):
        if not os.path.exists(f"/proc/{worker}") or open(f"/proc/{worker}/stat").read().split(") ")[1][0] == "Z":
            break
        subprocess.run(["sleep", "0.1"])
    else:
        pytest.fail(f"worker {worker} outlived its parent")


def test_sigint_inside_a_deferred_block_arrives_after_it():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        steps = []
        with pytest.raises(KeyboardInterrupt):
            with deferred_signals():
                os.kill(os.getpid(), signal.SIGINT)
                steps.append("after the signal")  # reached: the block is not interrupted
        assert steps == ["after the signal"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_ignored_sigint_stays_ignored():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred_signals():
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_die_with_parent_is_harmless_in_a_live_parent():
    code = (
        "import os; from ssprisk.runtime.processes import die_with_parent; die_with_parent(os.getppid()); print('ok')"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout == "ok\n"
