"""How the ``pansharp`` process ends (cli/ending.py): at once once nothing is left, else as Python does."""

import subprocess
import sys
import textwrap

import pytest

from pansharp_cli.cli.ending import exit_code


def run(body: str, tmp_path) -> subprocess.CompletedProcess:
    """``body`` in a fresh interpreter, after ``from pansharp_cli.cli.ending import finish``."""
    code = "from pansharp_cli.cli.ending import finish\n" + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("code, status", [(None, 0), (0, 0), (3, 3), (141, 141), ("bad things", 1)])
def test_exit_code_maps_as_sys_exit_does(code, status, capsys):
    assert exit_code(code) == status
    assert capsys.readouterr().err == ("bad things\n" if isinstance(code, str) else "")


def test_finish_keeps_the_status_runs_atexit_and_delivers_all_of_stdout(tmp_path):
    proc = run("""
        import atexit, sys
        atexit.register(lambda: open("atexit-ran", "w").close())
        sys.stdout.write("x" * 1_000_000 + "\\n")  # more than any pipe buffer: it must be flushed
        print("to stderr", file=sys.stderr)
        finish(3)
        print("never")
    """, tmp_path)
    assert proc.returncode == 3
    assert proc.stdout == "x" * 1_000_000 + "\n" and proc.stderr == "to stderr\n"
    assert (tmp_path / "atexit-ran").exists()


@pytest.mark.parametrize("end, torn_down", [("finish(0)", False), ("import sys; sys.exit(0)", True)])
def test_finish_skips_the_interpreters_teardown_when_nothing_is_left(tmp_path, end, torn_down):
    # A module global's finalizer runs in the normal teardown only: its file is the witness.
    proc = run(f"""
        class Teardown:
            def __del__(self, open=open):
                open("teardown-ran", "w").close()
        keep = Teardown()
        {end}
    """, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "teardown-ran").exists() == torn_down


def test_finish_waits_for_a_thread_still_at_work(tmp_path):
    # With a thread alive the normal teardown joins it: its last write is not cut.
    proc = run("""
        import threading, time
        def work():
            time.sleep(0.5)
            open("thread-done", "w").close()
        threading.Thread(target=work).start()
        finish(4)
    """, tmp_path)
    assert proc.returncode == 4, proc.stderr
    assert (tmp_path / "thread-done").exists()


def test_the_console_script_and_module_keep_their_exit_codes(tmp_path):
    cli = [sys.executable, "-m", "pansharp_cli.cli"]
    ok = subprocess.run([*cli, "--version"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and ok.stdout.startswith("pansharp ")
    missing = subprocess.run([*cli, "infer", str(tmp_path / "nope.tif"), "-o", str(tmp_path / "o.tif")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 1 and missing.stderr.startswith("error: ") and "nope.tif" in missing.stderr
    usage = subprocess.run([*cli, "infer"], capture_output=True, text=True, timeout=120)
    assert usage.returncode == 2 and "error:" in usage.stderr
