"""Bad files and faults, through the real CLI in subprocesses (issue 13, the file half).

Each case is refused early and cheaply (one ``teleop: error:`` line, no traceback,
no hang, little memory), or a fault keeps the work. Every subprocess runs with a
timeout, so a hang fails the test instead of freezing it, and with its address
space capped, so a regression fails by MemoryError instead of taking the machine.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

ADDRESS_SPACE = 3 << 30  # [bytes] ample for a real command (numba, MuJoCo, matplotlib)
TIMEOUT = 30.0  # [s] every refusal here takes about a second


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def teleop(*args: str, cwd: Path, timeout: float = TIMEOUT, code: str | None = None,
           **kwargs) -> subprocess.CompletedProcess[str]:
    """Run ``python -m teleop.cli ARGS`` (or ``python -c CODE ARGS``) with a timeout and a memory cap."""
    head = ["-c", code] if code is not None else ["-m", "teleop.cli"]
    streams = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE} | kwargs
    return subprocess.run([sys.executable, *head, *args], cwd=cwd, text=True, timeout=timeout,
                          preexec_fn=_limited, **streams)


_PEAK = """
import os, sys
from teleop.cli import main
try:
    code = main(sys.argv[2:])
finally:
    # VmHWM is this process's own peak since exec; the rusage a parent gets also counts
    # the pages a forked child shared with it, here the whole test runner.
    hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
    with open(sys.argv[1], "w") as f:
        f.write(hwm.split()[1])
sys.exit(code)
"""


def teleop_peak(*args: str, cwd: Path) -> tuple[subprocess.CompletedProcess[str], int]:
    """:func:`teleop` and the peak resident memory of that process alone [KiB]."""
    out = cwd / "peak.kib"
    r = teleop(str(out), *args, cwd=cwd, code=_PEAK)
    return r, int(out.read_text())


def assert_one_line_error(r: subprocess.CompletedProcess[str], *words: str, status: int = 2) -> str:
    """The command failed with ``status`` and one ``teleop...: error:`` line naming ``words``."""
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr
    assert r.returncode == status, (r.returncode, r.stderr)
    lines = [line for line in r.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A real recording and a real learner, made once for the module."""
    d = tmp_path_factory.mktemp("made")
    r = teleop("run", "--trials", "1", "--k", "0", "--seed", "1", "--record", str(d / "s.mcap"),
               "--save-learner", str(d / "l.npz"), "--out", str(d / "out"), cwd=d, timeout=120)
    assert r.returncode == 0, r.stderr
    return {"recording": d / "s.mcap", "learner": d / "l.npz"}


# Every command that reads a recording, FILE standing for it.
READERS = {
    "inspect": ["inspect", "FILE"],
    "replay": ["replay", "FILE"],
    "verify": ["replay", "FILE", "--verify"],
    "serve": ["replay", "FILE", "--serve", "--port", "0"],
    "train": ["train", "FILE", "--save-learner", "new.npz"],
    "replay-supervisor": ["run", "--supervisor", "replay:FILE", "--trials", "1", "--out", "out"],
}


def _argv(command: str, file: str) -> list[str]:
    return [a.replace("FILE", file) for a in READERS[command]]


# ---------------------------------------------------------------- not a regular file


@pytest.mark.parametrize("command", list(READERS))
def test_dev_zero_as_a_recording_is_refused_at_once(tmp_path: Path, command: str) -> None:
    # It used to be read to the end: memory grew without bound.
    r = teleop(*_argv(command, "/dev/zero"), cwd=tmp_path)
    assert_one_line_error(r, "'/dev/zero'", "character device", "only a regular file")


@pytest.mark.parametrize("command", list(READERS))
def test_a_fifo_as_a_recording_is_refused_without_blocking(tmp_path: Path, command: str) -> None:
    # Opening a FIFO with no writer blocked forever.
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    r = teleop(*_argv(command, str(fifo)), cwd=tmp_path)
    assert_one_line_error(r, "pipe.mcap", "FIFO", "only a regular file")


@pytest.mark.parametrize("command", ["inspect", "verify", "train"])
def test_stdin_as_a_recording_is_refused_without_reading_it(tmp_path: Path, command: str) -> None:
    # /proc/self/fd/0 on a pipe nobody writes to (and nobody closes): reading it blocked forever.
    read_end, write_end = os.pipe()
    try:
        r = teleop(*_argv(command, "/proc/self/fd/0"), cwd=tmp_path, stdin=read_end)
    finally:
        os.close(read_end)
        os.close(write_end)
    assert_one_line_error(r, "/proc/self/fd/0", "FIFO")


def test_a_sparse_gigabyte_is_refused_after_its_first_bytes(tmp_path: Path) -> None:
    # It used to be read whole (1 GB of memory) before its magic was checked.
    big = tmp_path / "big.mcap"
    subprocess.run(["truncate", "-s", "1G", str(big)], check=True)
    r, peak = teleop_peak("inspect", str(big), cwd=tmp_path)
    assert_one_line_error(r, "not an MCAP recording")
    assert peak < 300 * 1024, f"peak RSS {peak} KiB"  # an interpreter with numpy and MuJoCo, not a gigabyte


def test_a_recording_larger_than_the_limit_is_refused_by_its_size(tmp_path: Path) -> None:
    big = tmp_path / "big.mcap"
    with open(big, "wb") as f:
        f.write(b"\x89MCAP0\r\n")
        f.truncate((1 << 30) + 1)
    r = teleop("inspect", str(big), cwd=tmp_path)
    assert_one_line_error(r, "1073741825 bytes", "at most 1073741824")


# ---------------------------------------------------------------- hostile length fields


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def _mcap_with_chunk(path: Path, content_size: int, claimed: int | None = None) -> None:
    """An MCAP file whose one chunk holds ``content_size`` zero bytes, zstd-compressed (a few
    kB), and claims ``claimed`` (default: the same) as its uncompressed size."""
    import zstandard

    sink = zstandard.ZstdCompressor().compressobj(size=content_size)
    block = bytes(1 << 20)
    parts = [sink.compress(block[: min(len(block), content_size - i)]) for i in range(0, content_size, len(block))]
    data = b"".join(parts) + sink.flush()
    header = _record(0x01, _string("") + _string("hostile"))
    claimed = content_size if claimed is None else claimed
    chunk = _record(0x06, struct.pack("<QQQI", 0, 0, claimed, 0) + _string("zstd")
                    + struct.pack("<Q", len(data)) + data)
    path.write_bytes(b"\x89MCAP0\r\n" + header + chunk)


def test_a_chunk_claiming_a_gigabyte_is_refused_before_it_is_decompressed(tmp_path: Path) -> None:
    # A 40 kB chunk of a gigabyte of zeros: it used to be decompressed (1 GB), then read as
    # 119 million empty records.
    bomb = tmp_path / "bomb.mcap"
    _mcap_with_chunk(bomb, 1 << 30)
    assert bomb.stat().st_size < 1 << 20
    r, peak = teleop_peak("inspect", str(bomb), cwd=tmp_path)
    assert_one_line_error(r, "corrupted", "1073741824 bytes", "above the 67108864 teleop reads")
    assert peak < 300 * 1024, f"peak RSS {peak} KiB"


def test_a_zstd_frame_claiming_more_than_its_chunk_is_refused(tmp_path: Path) -> None:
    # zstd allocates what its frame header claims, whatever the chunk says.
    # It used to decompress the gigabyte, then read it as 119 million empty records.
    bomb = tmp_path / "bomb.mcap"
    _mcap_with_chunk(bomb, 1 << 30, claimed=1000)
    r, peak = teleop_peak("inspect", str(bomb), cwd=tmp_path)
    assert_one_line_error(r, "corrupted", "zstd frame claims 1073741824 bytes, the chunk 1000")
    assert peak < 300 * 1024, f"peak RSS {peak} KiB"


def test_a_zero_filled_record_is_refused_at_once(tmp_path: Path, made: dict[str, Path]) -> None:
    # A recording with zeros where its first record should be: each 9 zero bytes were read as
    # one empty record (two million of them here) before the data section's CRC failed.
    data = made["recording"].read_bytes()
    holed = tmp_path / "holed.mcap"
    holed.write_bytes(data[:8] + bytes(16 << 20) + data[8:])
    r = teleop("inspect", str(holed), cwd=tmp_path)
    assert_one_line_error(r, "corrupted at byte 8", "zero bytes where a record should start")


# ---------------------------------------------------------------- learner files


def _edit_learner(src: Path, dst: Path, **changes: np.ndarray) -> None:
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(dst, **arrays)


@pytest.mark.parametrize("value, words", [
    (np.nan, ["critic_weights holds 1 NaN or infinite values"]),
    (np.inf, ["critic_weights holds 1 NaN or infinite values"]),
    (1e300, ["magnitude 1e+300", "at most 1e+09"]),
])
def test_a_learner_with_nonfinite_or_absurd_weights_is_refused(tmp_path: Path, made: dict[str, Path],
                                                               value: float, words: list[str]) -> None:
    # It used to be accepted silently, and the actor never succeeded.
    with np.load(made["learner"]) as z:
        theta = z["critic_weights"].copy()
    theta[7] = value
    bad = tmp_path / "bad.npz"
    _edit_learner(made["learner"], bad, critic_weights=theta)
    r = teleop("run", "--eval", "--load-learner", str(bad), "--trials", "1", "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, "bad.npz", *words)


@pytest.mark.parametrize("name", ["BitGenerator"])
def test_a_learner_naming_no_concrete_bit_generator_is_refused(tmp_path: Path, made: dict[str, Path],
                                                               name: str) -> None:
    # "BitGenerator" (the abstract base) was a NotImplementedError traceback.
    with np.load(made["learner"]) as z:
        meta = json.loads(str(z["meta"]))
    meta["rng"]["bit_generator"] = name
    bad = tmp_path / "bad.npz"
    _edit_learner(made["learner"], bad, meta=np.array(json.dumps(meta)))
    r = teleop("run", "--eval", "--load-learner", str(bad), "--trials", "1", "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, f"unknown bit generator {name!r}", "allowed: MT19937, PCG64")


def test_a_learner_whose_array_header_claims_terabytes_is_refused(tmp_path: Path, made: dict[str, Path]) -> None:
    # numpy allocates the shape an .npy header names before reading: 8 TB here.
    bad = tmp_path / "bad.npz"
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }"
    header += " " * (63 - (10 + len(header)) % 64) + "\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + bytes(64)
    with zipfile.ZipFile(made["learner"]) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename, npy if info.filename == "critic_weights.npy" else src.read(info))
    r = teleop("run", "--eval", "--load-learner", str(bad), "--trials", "1", "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, "critic_weights claims 8000000000000 bytes")


@pytest.mark.parametrize("spec, words", [
    ({"memory_size": 10**12}, ["memory_size 1000000000000", "but 22950 weights"]),  # an 8 TB hashed table
    ({"memory_size": 22950, "n_tilings": 10**9}, ["n_tilings 1000000000", "[1, 1024]"]),  # 8 GB of offsets
])
def test_a_learner_whose_tile_coder_claims_terabytes_is_refused(tmp_path: Path, made: dict[str, Path],
                                                                 spec: dict[str, int], words: list[str]) -> None:
    # The tile coder and the learner's tables were allocated as the header said: a MemoryError traceback.
    with np.load(made["learner"]) as z:
        meta = json.loads(str(z["meta"]))
    meta["critic_tiles"].update(spec)
    meta["same_tiles"] = False
    bad = tmp_path / "bad.npz"
    _edit_learner(made["learner"], bad, meta=np.array(json.dumps(meta)))
    r = teleop("run", "--eval", "--load-learner", str(bad), "--trials", "1", "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, *words)


@pytest.mark.parametrize("kind", ["fifo", "dev"])
def test_a_learner_to_load_must_be_a_regular_file(tmp_path: Path, kind: str) -> None:
    target = "/dev/zero" if kind == "dev" else str(tmp_path / "l.npz")
    if kind == "fifo":
        os.mkfifo(target)
    r = teleop("run", "--eval", "--load-learner", target, "--trials", "1", "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, "--load-learner", "FIFO" if kind == "fifo" else "character device")


@pytest.mark.parametrize("command", ["train", "run"])
def test_a_fifo_as_the_learner_to_save_is_refused_without_blocking(tmp_path: Path, made: dict[str, Path],
                                                                   command: str) -> None:
    # The check that a learner may be replaced opened the FIFO and waited for a writer.
    fifo = tmp_path / "l.npz"
    os.mkfifo(fifo)
    args = (["train", str(made["recording"])] if command == "train"
            else ["run", "--trials", "1", "--out", "o"])
    r = teleop(*args, "--save-learner", str(fifo), cwd=tmp_path)
    assert_one_line_error(r, "l.npz", "FIFO")


# ---------------------------------------------------------------- sizes on the command line


@pytest.mark.parametrize("args, words", [
    (["ship", "--trials", str(10**10)], ["400000010000 trials", "at most 10000000"]),
    (["ship", "--runs", str(10**10)], ["50000000000000 trials", "at most 10000000"]),
    (["run", "--trials", str(10**10)], ["--trials", "positive integer up to 1000000", "10000000000"]),
])
def test_trials_and_runs_that_would_not_fit_are_refused_before_allocating(tmp_path: Path, args: list[str],
                                                                          words: list[str]) -> None:
    # ship: a MemoryError traceback; run: a run that would never end.
    r = teleop(*args, "--out", "o", cwd=tmp_path)
    assert_one_line_error(r, *words)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- a closed pipe


@pytest.mark.parametrize("args", [["inspect", "REC"], ["replay", "REC", "--verify"]])
def test_a_closed_stdout_ends_the_command_quietly(tmp_path: Path, made: dict[str, Path], args: list[str]) -> None:
    # `teleop inspect F | head -0`: the reader is gone before the first line is written.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        r = teleop(*[str(made["recording"]) if a == "REC" else a for a in args], cwd=tmp_path, stdout=write_end)
    finally:
        os.close(write_end)
    assert r.returncode == 141, r.stderr
    assert r.stderr == ""


# ---------------------------------------------------------------- faults keep the work

_DISK_FULL = textwrap.dedent("""
    import errno, sys
    import teleop.recording.writer

    recording = teleop.recording

    class Full:
        # A file on a disk that fills after LIMIT bytes: later writes fail with ENOSPC.
        def __init__(self, f, limit):
            self.f, self.left = f, limit
        def write(self, b):
            if len(b) > self.left:
                raise OSError(errno.ENOSPC, "No space left on device")
            self.left -= len(b)
            return self.f.write(b)
        def __getattr__(self, name):
            return getattr(self.f, name)

    opened = recording.writer._open_output
    recording.writer._open_output = lambda path: Full(opened(path), int(sys.argv[1]))
    from teleop.cli import main
    sys.exit(main(sys.argv[2:]))
""")


def test_a_full_disk_while_recording_keeps_the_results_and_the_learner(tmp_path: Path) -> None:
    # stop_recording() raised before the learner and results.json were saved: both were lost.
    rec, learner, out = tmp_path / "s.mcap", tmp_path / "l.npz", tmp_path / "out"
    r = teleop("60000", "run", "--trials", "6", "--k", "0", "--seed", "1", "--record", str(rec),
               "--save-learner", str(learner), "--out", str(out), cwd=tmp_path, code=_DISK_FULL, timeout=120)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 1, r.stderr
    prompt = "teleop run: error: recording"
    assert prompt in r.stderr and "No space left on device" in r.stderr
    # Said during the run (after the trial in which it failed), not only at the end.
    assert r.stderr.index(prompt) < r.stderr.rindex("6/6"), r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("teleop: error: recording")
    results = json.loads((out / "results.json").read_text())
    assert len(results["trials"]) == 6 and "No space left" in results["run"]["recording_error"]
    assert (out / "learning.png").stat().st_size > 0
    from teleop.learner import SupervisedActorCritic

    SupervisedActorCritic.load(learner)
    r = teleop("inspect", str(rec), cwd=tmp_path)  # what was written before is readable
    assert r.returncode == 1 and "CUT OFF" in r.stdout, r.stderr


_INTERRUPT_AFTER_RENAME = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path

    real_replace = os.replace

    def replace(src, dst):
        # Ctrl-C right after the learner is in place, before the results are.
        real_replace(src, dst)
        if Path(dst).name == "l.npz":
            os.kill(os.getpid(), signal.SIGINT)

    os.replace = replace
    from teleop.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def test_an_interrupt_after_the_learner_is_saved_still_leaves_the_whole_set(tmp_path: Path) -> None:
    # The learner was saved, the interrupt then ended the run: no results.json beside it.
    learner, out = tmp_path / "l.npz", tmp_path / "out"
    r = teleop("run", "--trials", "1", "--k", "0", "--seed", "1", "--save-learner", str(learner),
               "--out", str(out), cwd=tmp_path, code=_INTERRUPT_AFTER_RENAME, timeout=120)
    assert r.returncode == 130 and "interrupted" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert learner.is_file() and (out / "learning.png").is_file()
    assert json.loads((out / "results.json").read_text())["run"]["save_learner"] == str(learner)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.npz", "out"]  # no temporary left
    assert sorted(p.name for p in out.iterdir()) == ["learning.png", "results.json"]


_INTERRUPT_IN_COMPILER = textwrap.dedent("""
    import ctypes, os, signal, sys
    import teleop.learner as learner

    # numba compiles td_update at its first call, partly inside ctypes callbacks, where a
    # KeyboardInterrupt is printed and swallowed. Stand-in: Ctrl-C inside such a callback.
    def interrupt():
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # the handler runs here, inside the callback
            pass

    callback = ctypes.CFUNCTYPE(None)(interrupt)
    from teleop.kernels import td_update as compiled
    first = []

    def td_update(*args):
        if not first:
            first.append(True)
            callback()
        return compiled(*args)

    learner.td_update = td_update
    from teleop.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def test_ctrl_c_during_the_first_compile_ends_the_run(tmp_path: Path) -> None:
    # The interrupt was swallowed and the 2000-trial run went on.
    t0 = time.monotonic()
    r = teleop("run", "--trials", "2000", "--seed", "2", "--out", str(tmp_path / "o"), cwd=tmp_path,
               code=_INTERRUPT_IN_COMPILER, timeout=60)
    assert r.returncode == 130 and "interrupted" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "o").exists()


def test_signals_deferred_holds_ctrl_c_until_the_block_ends() -> None:
    from teleop.paths import signals_deferred

    reached = False
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the held signal's handler has run by now, without raising
            reached = True
    assert reached
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_message_too_large_to_read_back_is_not_written(tmp_path: Path) -> None:
    # The reader refuses a message above 1 MiB, so the writer must not write one: a note instead.
    from teleop.recording import Recorder, read_recording

    path = tmp_path / "r.mcap"
    with Recorder(path, metadata={}, attachments={}, initial_state=np.zeros(3)) as rec:
        rec.event(0.0, "note", text="x" * (2 << 20))
        rec.event(0.1, "note", text="small")
    events = read_recording(path).events
    assert [e.data["text"].split(":")[0] for e in events] == ["message on /events dropped", "small"]
    assert "above 1048576" in events[0].data["text"]
