"""Files are data, and bad data is one line: a binary file, a directory where a file goes, a
parameter file's bad value and a preset name that would drive the terminal are refused
before anything runs, exit status 2, one line that names the file (issue 25, item 6)."""

from __future__ import annotations

import pytest
from clirun import run_cli

from hfvctl.cli.options import printable

_RUN = ["simulate", "--t-final", "0.5", "--no-figures"]


def _one_line(res):
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hfvctl: error: "), res.stderr
    return lines[0]


@pytest.fixture
def files(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01 not text")
    bad_params = tmp_path / "params.toml"
    bad_params.write_text('m = "heavy"\n')
    folder = tmp_path / "a_folder.toml"
    folder.mkdir()
    return tmp_path, binary, bad_params, folder


@pytest.mark.parametrize("flag", ["--preset", "--params", "--disturbance", "--scenario",
                                  "--actuator-params"])
def test_a_binary_file_is_named_not_a_codec_error(files, flag):
    tmp, binary, _, _ = files
    line = _one_line(run_cli([*_RUN, flag, binary, "--out", tmp / "o"]))
    assert str(binary) in line and "not UTF-8 text" in line
    assert not (tmp / "o").exists()


@pytest.mark.parametrize("flag", ["--preset", "--params", "--disturbance", "--scenario"])
def test_a_directory_where_a_file_goes_is_named(files, flag):
    tmp, _, _, folder = files
    line = _one_line(run_cli([*_RUN, flag, folder, "--out", tmp / "o"]))
    assert str(folder) in line and "directory" in line


def test_a_parameter_files_bad_value_names_the_file(files):
    tmp, _, bad_params, _ = files
    line = _one_line(run_cli([*_RUN, "--params", bad_params, "--out", tmp / "o"]))
    assert str(bad_params) in line and "HFVParams.m" in line and "'heavy'" in line


def test_a_preset_name_that_would_drive_the_terminal_is_refused(tmp_path):
    text = run_cli(["preset", "tuned"]).stdout
    evil = tmp_path / "evil.toml"
    evil.write_text("\n".join('name = "x\\u001b[31mred\\nsecond line"' if ln.startswith("name =")
                              else ln for ln in text.splitlines()) + "\n")
    line = _one_line(run_cli([*_RUN, "--preset", evil, "--out", tmp_path / "o"]))
    assert "\x1b" not in line and "printable" in line and str(evil) in line


def test_terminal_text_shows_control_characters_escaped():
    assert printable("a\nb\x1b[0m\tc αβ ×") == "a\\nb\\x1b[0m\\tc αβ ×"


# ------------------------------------------------------------------ the study's directory

_CAMPAIGN = ["campaign", "--n", "2", "--t-final", "0.5", "--workers", "1",
             "--controllers", "aatc"]


@pytest.fixture(scope="module")
def a_store(tmp_path_factory):
    """A real campaign directory (its store, spec and tables), made once."""
    out = tmp_path_factory.mktemp("campaign") / "c"
    res = run_cli([*_CAMPAIGN, "--out", out])
    assert res.returncode == 0, res.stderr
    return out


def test_a_short_horizon_campaign_draws_its_figure(a_store):
    # the error bands dropped every sample before 1 s: an empty log axis raised after
    # all the runs (exit 2 once everything had been computed)
    assert (a_store / "campaign.png").stat().st_size > 0


@pytest.mark.parametrize("damage", ["header", "truncated", "garbage in the middle"])
@pytest.mark.parametrize("command", [_CAMPAIGN, ["worstcase", "--require", "envelope",
                                                 "--budget", "2", "--t-final", "0.5",
                                                 "--workers", "1"]])
def test_a_damaged_store_is_refused_before_any_run_and_left_as_it_is(a_store, tmp_path,
                                                                    damage, command):
    import os
    import shutil

    out = tmp_path / "c"
    shutil.copytree(a_store, out)
    store = out / "store.sqlite"
    for side in ("-wal", "-shm"):   # the reference's committed pages are in the main file
        (out / f"store.sqlite{side}").unlink(missing_ok=True)
    data = bytearray(store.read_bytes())
    if damage == "header":
        data[:16] = b"not a database!!"
    elif damage == "truncated":
        data = data[: len(data) // 2 + 100]
    else:
        middle = len(data) // 2
        data[middle:middle + 4096] = os.urandom(4096)
    store.write_bytes(bytes(data))
    before = store.read_bytes()
    res = run_cli([*command, "--out", out])
    line = _one_line(res)
    assert str(store) in line and "not a readable hfvctl store" in line
    assert res.stdout == "" and store.read_bytes() == before   # no run, nothing written


@pytest.mark.parametrize("where", ["a file", "through a file"])
def test_an_out_that_cannot_be_a_directory_is_refused_before_any_run(tmp_path, where):
    blocker = tmp_path / "results"
    blocker.write_text("mine\n")
    out = blocker if where == "a file" else blocker / "sub" / "c"
    line = _one_line(run_cli([*_CAMPAIGN, "--out", out]))
    assert "is a file, not a directory" in line and str(blocker) in line
    assert blocker.read_text() == "mine\n"


def test_a_second_writer_is_refused_naming_the_first_and_a_killed_one_leaves_no_lock(tmp_path):
    import os
    import signal
    import subprocess
    import time

    from clirun import CLI

    out = tmp_path / "c"
    # 16 runs of 200 s, ≈ 8 s after the lock appears: the first is still writing when the
    # second (this process: its modules loaded) tries, and the resume is short
    args = ["campaign", "--n", "16", "--t-final", "200", "--workers", "1", "--controllers",
            "aatc", "--no-figures", "--out", str(out)]
    first = subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    lock = out / "store.sqlite.lock"
    deadline = time.monotonic() + 60
    while not (lock.exists() and lock.read_text().startswith("process")):
        assert time.monotonic() < deadline and first.poll() is None
        time.sleep(0.05)
    try:
        line = _one_line(run_cli(args))
        assert f"is being written by process {first.pid}" in line and "campaign" in line
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
    # the OS dropped the lock with the process: the same command resumes and finishes
    again = run_cli(args)
    assert again.returncode == 0, again.stderr
    assert "16/16" in again.stdout or "16/16" in again.stderr
    assert os.path.exists(out / "summary.json")


@pytest.mark.parametrize("command", [_CAMPAIGN, ["worstcase", "--require", "envelope",
                                                 "--budget", "2", "--t-final", "0.5"]])
def test_a_scheduler_nobody_answers_at_is_refused_at_once_and_nothing_is_written(tmp_path,
                                                                                command):
    import socket
    import time

    with socket.socket() as s:   # a loopback port that was free a moment ago: nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "c"
    t0 = time.monotonic()
    line = _one_line(run_cli([*[a for a in command if a not in ("--workers", "1")],
                              "--scheduler", f"127.0.0.1:{port}", "--out", out]))
    assert time.monotonic() - t0 < 5
    assert f"no scheduler answers at 127.0.0.1:{port}" in line and not out.exists()


@pytest.mark.parametrize("command", [_CAMPAIGN, ["worstcase", "--require", "envelope",
                                                 "--budget", "2", "--t-final", "0.5"]])
def test_a_scheduler_that_accepts_but_never_answers_is_refused_within_5_s(tmp_path, command):
    import socket
    import threading
    import time

    server = socket.socket()   # accepts every connection on loopback and says nothing
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    held = []
    threading.Thread(target=lambda: [held.append(server.accept()) for _ in range(8)],
                     daemon=True).start()
    out = tmp_path / "c"
    try:
        t0 = time.monotonic()
        line = _one_line(run_cli([*[a for a in command if a not in ("--workers", "1")],
                                  "--scheduler", f"127.0.0.1:{port}", "--out", out]))
        took = time.monotonic() - t0
    finally:
        server.close()
    assert took < 5, took
    assert "does not answer Dask's handshake" in line and not out.exists()


def _read_only(path):
    """Make ``path`` unwritable even for root (the immutable flag; chmod elsewhere)."""
    import contextlib
    import os
    import subprocess

    @contextlib.contextmanager
    def guard():
        if os.geteuid() == 0:
            subprocess.run(["chattr", "+i", str(path)], check=True)
            try:
                yield
            finally:
                subprocess.run(["chattr", "-i", str(path)], check=True)
        else:
            mode = path.stat().st_mode
            path.chmod(0o555)
            try:
                yield
            finally:
                path.chmod(mode)

    return guard()


@pytest.mark.parametrize("command", [_CAMPAIGN, ["worstcase", "--require", "envelope",
                                                 "--budget", "2", "--t-final", "0.5"]])
def test_a_read_only_out_is_refused_before_any_run(tmp_path, command):
    import os

    out = tmp_path / "ro"
    out.mkdir()
    with _read_only(out):
        assert not os.access(out, os.W_OK)   # the premise: nobody may write here
        res = run_cli([*command, "--out", out])
        line = _one_line(res)
    assert f"--out {str(out)!r}" in line and "is not writable" in line
    assert list(out.iterdir()) == [] and res.stdout == ""
